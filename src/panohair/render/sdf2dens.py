"""SDF → density, paper Eq. 1 with a learnable β.

The paper prints Eq. 1 as (1/β)·Ψ_β(s), with Ψ_β the CDF of a zero-mean Laplace distribution of
scale β: Ψ_β(s) = ½·exp(s/β) for s ≤ 0 and 1 − ½·exp(−s/β) for s > 0. That is high where s > 0.
Our SDF is negative inside and positive outside (DESIGN.md), so we apply it to −s, which is
VolSDF's form:

    σ(s) = (1/β)·Ψ_β(−s) = (1/β)·(1 − ½·exp(s/β))   for s < 0   (inside: → 1/β)
                         = (1/β)·½·exp(−s/β)         for s ≥ 0   (outside: → 0)

with σ(0) = 1/(2β). Both branches are written with exp(−|s|/β) ∈ (0, 1], and s is first clamped to
±80β (a constant bound: e^{−80} ≈ 2e-35, below anything float32 density can resolve against 1/β),
so s/β never overflows and neither value nor gradient is ever inf or NaN, however large |s|/β is.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["SDF2Dens", "sdf_to_density"]

_RATIO_MAX = 80.0
"""|s|/β beyond which σ is taken as its limit (relative change < e^{−80})."""


def sdf_to_density(sdf: Tensor, beta: Tensor | float) -> Tensor:
    """Density σ = (1/β)·Ψ_β(−s) of signed distances (negative inside).

    sdf: (...) any shape. beta: positive scalar or tensor broadcastable to ``sdf`` (learnable: a
    gradient flows to it). Returns σ with the broadcast shape, in (0, 1/β]. Differentiable in both
    arguments and finite in value and gradient for any finite s and β > 0 (e.g. s = ±1e4 with
    β = 1e-4).
    """
    beta = torch.as_tensor(beta, dtype=sdf.dtype, device=sdf.device)
    bound = _RATIO_MAX * beta.detach()
    sdf = torch.clamp(sdf, min=-bound, max=bound)
    # clamp keeps the branch not taken at exp(0) = 1 so that its (masked) gradient is finite;
    # at s = 0 the outside branch is taken and clamp_min passes the gradient, giving the exact
    # derivative −1/(2β²) (σ is C¹ there).
    outside = 0.5 * torch.exp(-sdf.clamp_min(0.0) / beta)
    inside = 1.0 - 0.5 * torch.exp(sdf.clamp_max(0.0) / beta)
    return torch.where(sdf >= 0, outside, inside) / beta


def _inverse_softplus(y: float) -> float:
    """x with softplus(x) = y > 0 (stable for small and large y)."""
    return y + math.log(-math.expm1(-y))


class SDF2Dens(nn.Module):
    """Paper Eq. 1 as a module with a learnable β (see :func:`sdf_to_density`).

    β = β_min + softplus(ρ), ρ the parameter. Why this form: β is a scale that training shrinks
    by orders of magnitude (from about 1e-2 towards 1e-3 and below). For β ≪ 1 softplus(ρ) ≈ e^ρ,
    so an optimiser step on ρ changes β by a *relative* amount (Adam's step of ~lr on ρ is a
    factor e^{±lr} on β), where β = |ρ| would change it by an absolute lr and could jump across
    zero to β_min. β_min keeps the density bounded (σ ≤ 1/β_min) and the inverse finite;
    softplus keeps β > β_min with a gradient that never vanishes abruptly.

    Args:
        beta_init: initial β (must exceed ``beta_min``); 0.01 is a soft start on a head of
            radius ~0.3.
        beta_min: lower bound of β.
        learnable: if False, ρ is a buffer (fixed β).
    """

    def __init__(self, beta_init: float = 0.01, beta_min: float = 1e-4, learnable: bool = True):
        super().__init__()
        if not beta_init > beta_min >= 0:
            raise ValueError(f"need beta_init > beta_min >= 0, got {beta_init}, {beta_min}")
        self.beta_min = float(beta_min)
        rho = torch.tensor(_inverse_softplus(beta_init - beta_min), dtype=torch.float32)
        if learnable:
            self.rho = nn.Parameter(rho)
        else:
            self.register_buffer("rho", rho)

    @property
    def beta(self) -> Tensor:
        """Current β, a 0-dim tensor (differentiable w.r.t. ρ)."""
        return self.beta_min + nn.functional.softplus(self.rho)

    def forward(self, sdf: Tensor) -> Tensor:
        """Density (...) of signed distances ``sdf`` (...)."""
        return sdf_to_density(sdf, self.beta.to(sdf.dtype))

    def extra_repr(self) -> str:
        return f"beta={float(self.beta.detach()):.4g}, beta_min={self.beta_min:g}"
