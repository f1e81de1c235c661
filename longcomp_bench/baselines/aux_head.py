"""The auxiliary difficulty head: Linear(h' -> 3) regressing the 2/4/6 s Kalman difficulty.

Targets are the Kalman final-displacement errors in metres (``docs/features.md``, "Kalman difficulty"), with -1
where a horizon is undefined; those entries are masked out of the MSE. The head predicts
difficulty divided by ``target_scale_m`` (our choice, 10 m), which keeps the loss on the scale of the
trajectory terms without changing what is regressed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError


@dataclass(frozen=True)
class AuxConfig(ConfigBase):
    """Settings of the auxiliary head.

    Attributes:
        weight: factor of the masked MSE in the total loss.
        target_scale_m: metres per unit of the head's output.
    """

    weight: float = 1.0
    target_scale_m: float = 10.0

    def __post_init__(self) -> None:
        if self.weight < 0 or self.target_scale_m <= 0:
            raise ConfigError(f"invalid AuxConfig {self}")


class AuxDifficultyHead(nn.Module):
    """Linear(hidden_dim -> 3): predicted Kalman difficulty at 2, 4 and 6 s."""

    def __init__(self, hidden_dim: int, config: AuxConfig = AuxConfig()) -> None:
        super().__init__()
        self.config = config
        self.linear = nn.Linear(hidden_dim, 3)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """(B, hidden_dim) -> (B, 3) difficulty in units of ``target_scale_m``."""
        return self.linear(h)

    def metres(self, h: torch.Tensor) -> torch.Tensor:
        """(B, hidden_dim) -> (B, 3) predicted difficulty in metres."""
        return self.forward(h) * self.config.target_scale_m

    def loss(self, prediction: torch.Tensor, kalman: torch.Tensor) -> torch.Tensor:
        """Masked MSE between ``prediction`` (B, 3, scaled units) and ``kalman`` (B, 3, metres, -1 = none)."""
        return masked_mse(prediction, kalman / self.config.target_scale_m, kalman >= 0)


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the entries where ``mask`` is True; 0 when there is none.

    Args:
        prediction: (B, H) predictions.
        target: (B, H) targets (any value where masked out).
        mask: (B, H) bool.

    Returns:
        A scalar tensor.
    """
    weight = mask.to(prediction.dtype)
    squared = (prediction - torch.where(mask, target, prediction.detach())) ** 2 * weight
    return squared.sum() / weight.sum().clamp_min(1.0)
