"""TMN-inspired refinement of a bottleneck representation, gated by context latents.

Following the paper (section IV-D) and task-modular networks: ``N`` layers of ``M`` MLP modules.
Every layer-1 module reads the focal agent's encoding ``h``; module ``m`` of layer ``l > 1`` reads
the softmax-weighted sum of layer ``l - 1``'s outputs, with weights from a gating MLP
``G([z_e', z_s'])``; a final softmax-weighted sum of the last layer's outputs goes through a
linear head back to the size of ``h``, added to ``h`` (residual form): ``h' = h + W y``.

The gating MLP's last layer is zero-initialised, so every softmax starts uniform and the context
latents take effect only as training moves that layer. Modules are evaluated together as one
batched matrix product per layer (parameters of shape ``(M, in, out)``), not one by one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from longcomp_bench.core.config import ConfigBase
from longcomp_bench.errors import ConfigError


@dataclass(frozen=True)
class TMNConfig(ConfigBase):
    """Shape of the refinement (paper: N = 3 layers of M = 12 modules, z of 2 x 16 dims).

    Attributes:
        num_layers: module layers N.
        num_modules: modules per layer M.
        module_dim: output width of every module (one Linear + ReLU).
        gate_hidden: hidden width of the gating MLP.
        latent_dim: size of ``[z_e', z_s']``.
        residual: ``h' = h + head(y)`` when True, ``h' = head(y)`` otherwise.
    """

    num_layers: int = 3
    num_modules: int = 12
    module_dim: int = 32
    gate_hidden: int = 64
    latent_dim: int = 32
    residual: bool = True

    def __post_init__(self) -> None:
        if min(self.num_layers, self.num_modules, self.module_dim, self.gate_hidden, self.latent_dim) < 1:
            raise ConfigError(f"invalid TMNConfig {self}")

    @property
    def num_gate_outputs(self) -> int:
        """Logits of the (N - 1) M x M inter-layer weightings plus the M output weights."""
        return (self.num_layers - 1) * self.num_modules**2 + self.num_modules


class ModuleLayer(nn.Module):
    """``M`` independent Linear + ReLU modules applied to ``M`` inputs at once."""

    def __init__(self, num_modules: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_modules, in_dim, out_dim))
        self.bias = nn.Parameter(torch.zeros(num_modules, out_dim))
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default init, per module
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, M, in) -> (B, M, out)."""
        return torch.relu(torch.einsum("bmi,mio->bmo", x, self.weight) + self.bias)


class GatingNetwork(nn.Module):
    """``G([z_e', z_s'])``: softmax weightings of the module layers, uniform at initialisation."""

    def __init__(self, config: TMNConfig) -> None:
        super().__init__()
        self.config = config
        self.hidden = nn.Linear(config.latent_dim, config.gate_hidden)
        self.out = nn.Linear(config.gate_hidden, config.num_gate_outputs)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, z: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Gating weights from latents.

        Args:
            z: (B, latent_dim) ``[z_e', z_s']``.

        Returns:
            ``(between, final)``: ``N - 1`` tensors (B, M, M) whose row ``m`` weights the previous
            layer's outputs for module ``m`` (rows sum to 1), and (B, M) weights of the last layer.
        """
        c = self.config
        m = c.num_modules
        logits = self.out(torch.relu(self.hidden(z)))
        between = [
            torch.softmax(logits[:, i * m * m : (i + 1) * m * m].reshape(-1, m, m), dim=-1)
            for i in range(c.num_layers - 1)
        ]
        final = torch.softmax(logits[:, (c.num_layers - 1) * m * m :], dim=-1)
        return between, final


class TMNRefiner(nn.Module):
    """h -> h': the TMN-inspired refinement of the focal agent's bottleneck encoding."""

    def __init__(self, hidden_dim: int, config: TMNConfig = TMNConfig()) -> None:
        super().__init__()
        self.config = config
        self.hidden_dim = hidden_dim
        dims = [hidden_dim] + [config.module_dim] * config.num_layers
        self.layers = nn.ModuleList(
            ModuleLayer(config.num_modules, dims[i], dims[i + 1]) for i in range(config.num_layers)
        )
        self.gate = GatingNetwork(config)
        self.head = nn.Linear(config.module_dim, hidden_dim)

    def forward(self, h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Refine ``h`` (B, hidden_dim) under latents ``z`` (B, latent_dim); returns h' (B, hidden_dim)."""
        between, final = self.gate(z)
        x = self.layers[0](h[:, None, :].expand(-1, self.config.num_modules, -1))
        for layer, weights in zip(self.layers[1:], between):
            x = layer(torch.einsum("bts,bsd->btd", weights, x))
        y = self.head(torch.einsum("bs,bsd->bd", final, x))
        return h + y if self.config.residual else y


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
