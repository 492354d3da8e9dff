"""Growing strands from the roots along the orientation field, inside the hair volume.

Each strand starts at its root, lifts off the scalp along the normal, and integrates the line field
with the midpoint rule at a fixed step. The field has no sign, so the sign is taken from the
strand's previous heading; the first heading uses the *growth hint* — away from the crown axis and
down, the way hair falls (root → tip) — plus the scalp normal. After each step a point that left
the hair volume is pulled back along −∇G_h onto the volume's inner side (strands slide along the
outer surface, as real hair lies under it); a strand stops when that fails to make progress (the
tip of the hair: the volume ends there), when it turns by more than 60° in one step, or at
``max_length``. Polylines are resampled to ``n_points`` at equal arclength.

All strands advance together (one batched step per iteration, finished strands masked).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.strands.fields import GridField, OrientationField

__all__ = ["grow_strands", "growth_hint", "resample_polylines"]


def growth_hint(points: Tensor, crown_axis_origin=(0.0, 0.05, -0.02)) -> Tensor:
    """(M, 3) unit directions away from the vertical crown axis and down: normalize(ρ̂ − ŷ)."""
    c = torch.tensor(crown_axis_origin, dtype=points.dtype, device=points.device)
    d = points - c
    rho = torch.stack([d[:, 0], torch.zeros_like(d[:, 0]), d[:, 2]], -1)
    rho = F.normalize(rho, dim=-1, eps=1e-9)
    down = torch.tensor([0.0, 1.0, 0.0], dtype=points.dtype, device=points.device)
    return F.normalize(rho - down, dim=-1)


def resample_polylines(poly: Tensor, n_points: int) -> tuple[Tensor, Tensor]:
    """Equal-arclength resampling: poly (..., S, 3) (repeated tail points allowed) →
    ((..., n_points, 3), lengths (...))."""
    seg = (poly[..., 1:, :] - poly[..., :-1, :]).norm(dim=-1)
    cum = torch.cat((torch.zeros_like(seg[..., :1]), torch.cumsum(seg, -1)), -1)
    length = cum[..., -1]
    t = torch.linspace(0.0, 1.0, n_points, device=poly.device, dtype=poly.dtype)
    target = (length.unsqueeze(-1) * t).contiguous()
    i1 = torch.searchsorted(cum.contiguous(), target, right=False).clamp(1, poly.shape[-2] - 1)
    i0 = i1 - 1
    c0, c1 = cum.gather(-1, i0), cum.gather(-1, i1)
    w = ((target - c0) / (c1 - c0).clamp_min(1e-12)).clamp(0.0, 1.0).unsqueeze(-1)

    def pick(i: Tensor) -> Tensor:
        return poly.gather(-2, i.unsqueeze(-1).expand(*i.shape, 3))

    p0, p1 = pick(i0), pick(i1)
    return p0 + w * (p1 - p0), length


@torch.no_grad()
def grow_strands(roots: Tensor, normals: Tensor, volume: GridField, orientation: OrientationField,
                 n_points: int = 100, step: float = 0.002, max_length: float = 0.7,
                 lift: float = 0.5, min_progress: float = 0.5) -> tuple[Tensor, Tensor]:
    """Strands (R, n_points, 3) from roots (R, 3) with outward scalp normals (R, 3), and their
    lengths (R,). ``lift``: weight of the scalp normal in the first heading; ``min_progress``: the
    share of a step a pulled-back point must still advance for the strand to go on."""
    r = roots.shape[0]
    steps = max(2, int(math.ceil(max_length / step)))
    poly = roots.new_zeros(r, steps + 1, 3)
    poly[:, 0] = roots
    p = roots.clone()
    hint = growth_hint(roots)
    o0 = orientation(roots + 2 * step * normals, hint)
    heading = F.normalize(o0 + lift * normals, dim=-1)
    active = torch.ones(r, dtype=torch.bool, device=roots.device)
    for i in range(1, steps + 1):
        if not active.any():
            poly[:, i:] = p[:, None]
            break
        idx = active.nonzero().squeeze(-1)
        pa, ha = p[idx], heading[idx]
        d1 = orientation(pa, ha)
        mid = pa + 0.5 * step * d1
        d2 = orientation(mid, d1)
        if i <= 3:  # leave the scalp first: the field is tangent to it
            d2 = F.normalize(d2 + lift * normals[idx], dim=-1)
        nxt = pa + step * d2
        g = volume(nxt)
        out = g > 0
        if out.any():
            grad = volume.gradient(nxt[out])
            # one Newton step onto the boundary, then a tenth of a voxel inward
            fix = (g[out] + 0.1 * volume.spacing) / grad.pow(2).sum(-1).clamp_min(1e-12)
            nxt[out] = nxt[out] - fix[:, None] * grad
        moved = nxt - pa
        advance = (moved * ha).sum(-1)
        turned = F.cosine_similarity(moved, ha, dim=-1) < math.cos(math.radians(60.0))
        stop = (volume(nxt) > 0) | (advance < min_progress * step) | (turned & (i > 3))
        keep = ~stop
        new_p = torch.where(keep[:, None], nxt, pa)
        p[idx] = new_p
        heading[idx] = torch.where(keep[:, None], F.normalize(moved, dim=-1), ha)
        active[idx[stop]] = False
        poly[:, i] = p
    return resample_polylines(poly, n_points)
