"""Deep embedded clustering (DEC / IDEC) pieces: soft assignment, target distribution, KL loss.

Xie et al. 2016 (DEC) and Guo et al. 2017 (IDEC): a Student's t kernel between latents and
learnable cluster centres gives soft assignments Q; the sharpened target P pulls Q towards
confident assignments. The clustering loss is KL(P || Q).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def student_t_assignment(z: Tensor, centres: Tensor, alpha: float = 1.0) -> Tensor:
    """Soft assignment of latents to cluster centres.

    ``q_ij ~ (1 + ||z_i - mu_j||^2 / alpha)^(-(alpha + 1) / 2)``, normalised over clusters ``j``;
    with ``alpha = 1`` this is ``(1 + ||z_i - mu_j||^2)^-1``.

    Args:
        z: (N, L) latents.
        centres: (K, L) cluster centres.
        alpha: degrees of freedom of the Student's t kernel.

    Returns:
        (N, K) assignment probabilities; every row sums to 1.
    """
    sq_dist = (z.unsqueeze(1) - centres.unsqueeze(0)).pow(2).sum(dim=2)
    kernel = (1.0 + sq_dist / alpha).pow(-(alpha + 1.0) / 2.0)
    return kernel / kernel.sum(dim=1, keepdim=True)


def target_distribution(q: Tensor) -> Tensor:
    """DEC target ``p_ij ~ q_ij^2 / f_j`` with cluster frequency ``f_j = sum_i q_ij``, normalised over j.

    Args:
        q: (N, K) soft assignments over the whole set the target is refreshed on.

    Returns:
        (N, K) target probabilities (detached); every row sums to 1.
    """
    q = q.detach()
    weight = q.pow(2) / q.sum(dim=0, keepdim=True)
    return weight / weight.sum(dim=1, keepdim=True)


def kl_divergence(p: Tensor, q: Tensor, eps: float = 1e-12) -> Tensor:
    """``KL(P || Q)`` summed over clusters and averaged over rows (scalar).

    Args:
        p: (N, K) target distribution.
        q: (N, K) soft assignments.
        eps: guard inside the logarithms, so a zero probability contributes 0, not NaN.
    """
    return (p * (torch.log(p + eps) - torch.log(q + eps))).sum(dim=1).mean()


class ClusteringLayer(nn.Module):
    """Learnable cluster centres ``mu`` (K, L) and the soft assignment Q."""

    def __init__(self, n_clusters: int, latent_dim: int, alpha: float = 1.0) -> None:
        super().__init__()
        self.alpha = alpha
        self.centres = nn.Parameter(torch.zeros(n_clusters, latent_dim))

    def forward(self, z: Tensor) -> Tensor:
        """(N, L) latents -> (N, K) soft assignments."""
        return student_t_assignment(z, self.centres, self.alpha)
