"""Visible surface points by the first sign change of the SDF along rays (paper §3).

Our SDF is negative inside, positive outside. A ray *enters* the surface between consecutive
samples i, i + 1 with s_i > 0 and s_{i+1} ≤ 0; the first such pair along the ray (from the camera)
is the visible surface. Rays whose first sample is already inside (s_0 ≤ 0) only count a later
re-entry. The crossing depth is the zero of the line through (t_i, s_i) and (t_{i+1}, s_{i+1}):

    t* = t_i + s_i · (t_{i+1} − t_i) / (s_i − s_{i+1}),

which is differentiable in the SDF values (and the depths), so losses on surface points reach the
SDF network. The choice of bracket is discrete (no gradient), like any root finder's.

Accuracy of the plain interpolation: the SDF of a sphere of radius r along a ray has second
derivative ≤ 1/r at the surface, so with sample spacing Δ the interpolated point is within
Δ²/(8r) of the surface in SDF value (≈ 5e-5 for Δ = 0.011, r = 0.3); ``refine_steps`` of
(Illinois) false position inside the bracket shrink this further, and shrink the bracket on both
sides, so that the chord's gradient tends to the implicit-function derivative −(∂s/∂θ)/(∂s/∂t).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["SurfaceHit", "find_surface", "first_sign_change"]


def _bracket(sdf: Tensor) -> tuple[Tensor, Tensor]:
    """Index (...) of the first entering pair (s_i > 0 ≥ s_{i+1}) of sdf (..., S), and hit (...)."""
    enter = (sdf[..., :-1] > 0) & (sdf[..., 1:] <= 0)  # (..., S − 1)
    hit = enter.any(-1)
    idx = enter.to(torch.uint8).argmax(-1)  # first True (0 where none)
    return idx, hit


def _interpolate(
    ta: Tensor, tb: Tensor, sa: Tensor, sb: Tensor, hit: Tensor, miss: Tensor
) -> Tensor:
    """Zero crossing of the chord (ta, sa)–(tb, sb) where ``hit``, ``miss`` elsewhere (all (...))."""
    denom = torch.where(hit, sa - sb, torch.ones_like(sa))  # > 0 where hit (sa > 0 ≥ sb)
    num = torch.where(hit, sa, torch.zeros_like(sa))
    return torch.where(hit, ta + num * (tb - ta) / denom, miss)


def first_sign_change(
    sdf: Tensor, t: Tensor, miss_depth: float | Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Depth of the first outside → inside crossing of SDF samples along each ray.

    sdf: (..., S) SDF values at the sorted depths t (..., S). Returns t_hit (...) (linearly
    interpolated, differentiable in ``sdf`` and ``t``) and hit (...) bool. Rays without a crossing
    get ``miss_depth`` (default: their last depth t[..., −1]), finite, with zero gradient w.r.t.
    ``sdf``.
    """
    if sdf.shape != t.shape:
        raise ValueError(f"sdf and t must have the same shape, got {tuple(sdf.shape)}, {tuple(t.shape)}")
    idx, hit = _bracket(sdf)
    i0, i1 = idx[..., None], idx[..., None] + 1
    sa, sb = sdf.gather(-1, i0)[..., 0], sdf.gather(-1, i1)[..., 0]
    ta, tb = t.gather(-1, i0)[..., 0], t.gather(-1, i1)[..., 0]
    if miss_depth is None:
        miss = t[..., -1]
    else:
        miss = torch.as_tensor(miss_depth, dtype=t.dtype, device=t.device).expand_as(ta)
    return _interpolate(ta, tb, sa, sb, hit, miss), hit


@dataclass
class SurfaceHit:
    """Surface points of rays (B, R): points (B, R, 3), depth t (B, R), hit (B, R) bool.
    Points of missed rays are origin + t·dir at the miss depth (finite, not on the surface)."""

    points: Tensor
    t: Tensor
    hit: Tensor


def find_surface(
    sdf_fn: Callable[[Tensor], Tensor] | None,
    origins: Tensor,
    dirs: Tensor,
    t: Tensor,
    sdf: Tensor | None = None,
    refine_steps: int = 0,
    miss_depth: float | None = None,
) -> SurfaceHit:
    """Visible surface points of rays from samples, optionally refined.

    sdf_fn: points (B, M, 3) → SDF (B, M) (needed unless ``sdf`` is given and refine_steps = 0).
    origins, dirs: (B, R, 3); t: (B, R, S) sorted sample depths; sdf: optional (B, R, S) SDF at
    those samples (e.g. :attr:`RenderOutput.raw`), evaluated with ``sdf_fn`` when None.
    The first entering bracket (see :func:`first_sign_change`) is narrowed by ``refine_steps``
    steps of Illinois false position (each one sdf_fn call on (B, R) points, without gradient);
    the result is the chord zero of the final bracket, whose two end SDF values carry the
    gradient (the given ``sdf`` values when refine_steps = 0, one more sdf_fn call on (B, 2R)
    points otherwise).
    Returns :class:`SurfaceHit`; missed rays have t = ``miss_depth`` (default t[..., −1]).
    """
    b, r, s = t.shape
    if origins.shape != (b, r, 3) or dirs.shape != (b, r, 3):
        raise ValueError("origins and dirs must be (B, R, 3) matching t (B, R, S)")
    if sdf is None:
        if sdf_fn is None:
            raise ValueError("need sdf_fn or sdf")
        pts = origins[:, :, None] + t[..., None] * dirs[:, :, None]
        sdf = sdf_fn(pts.reshape(b, r * s, 3)).reshape(b, r, s)
    if refine_steps > 0 and sdf_fn is None:
        raise ValueError("refine_steps > 0 needs sdf_fn")

    idx, hit = _bracket(sdf)
    i0, i1 = idx[..., None], idx[..., None] + 1
    ta, tb = t.gather(-1, i0)[..., 0], t.gather(-1, i1)[..., 0]
    sa, sb = sdf.gather(-1, i0)[..., 0], sdf.gather(-1, i1)[..., 0]
    miss = t[..., -1] if miss_depth is None else torch.full_like(ta, float(miss_depth))

    if refine_steps > 0:
        with torch.no_grad():
            # Illinois false position: like regula falsi, but an end kept twice in a row has its
            # SDF value halved for the next step, so both ends converge to the root.
            ta, tb, qa, qb = ta.detach(), tb.detach(), sa.detach(), sb.detach()
            last = torch.zeros_like(hit, dtype=torch.int8)  # +1: a moved last, −1: b moved last
            for _ in range(refine_steps):
                tm = _interpolate(ta, tb, qa, qb, hit, ta)
                sm = sdf_fn(origins + tm[..., None] * dirs).reshape(b, r)
                out = sm > 0
                ta, qa = torch.where(out, tm, ta), torch.where(out, sm, qa)
                tb, qb = torch.where(out, tb, tm), torch.where(out, qb, sm)
                qb = torch.where(out & (last == 1), 0.5 * qb, qb)
                qa = torch.where(~out & (last == -1), 0.5 * qa, qa)
                last = torch.where(out, 1, -1).to(torch.int8)
        ends = torch.stack([ta, tb], -1)  # (B, R, 2)
        pts = origins[:, :, None] + ends[..., None] * dirs[:, :, None]
        s_ends = sdf_fn(pts.reshape(b, 2 * r, 3)).reshape(b, r, 2)
        sa, sb = s_ends[..., 0], s_ends[..., 1]
        # Same function, same points: signs agree with the no-grad pass; guard against a
        # non-deterministic sdf_fn anyway.
        hit = hit & (sa > 0) & (sb <= 0)

    t_hit = _interpolate(ta, tb, sa, sb, hit, miss)
    points = origins + t_hit[..., None] * dirs
    return SurfaceHit(points=points, t=t_hit, hit=hit)
