"""Growing strands from the roots along the orientation field, inside the hair volume.

Each strand starts at its root, rises along the scalp normal to a random height in the hair (hair
lies in layers; :data:`RISE_RANGE`), and integrates the line field with the midpoint rule at a
fixed step, keeping its distance to the outer surface. The field has no sign, so the sign is
taken from the strand's previous heading; the first heading uses the *growth hint* — away from
the crown axis and down, the way hair falls (root → tip). The depth is kept by one Newton step on the distance, skipped
where |∇d| < :data:`RIDGE_GRADIENT` (a ridge, where two sheets of surface are equally far:
there the step jumped and the strand stopped; skipping it took the strands on the exact teacher
fields from 46 % to 49 % within 20 % of the true lengths). After each step a point that left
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

__all__ = ["MAX_LENGTH", "RISE_RANGE", "check_divert_options", "grow_strands", "growth_hint", "resample_polylines"]

RIDGE_GRADIENT = 0.7
"""|∇d| below which a strand does not correct its depth (d: the distance to the outer surface)."""

MAX_LENGTH = 1.0
"""The longest strand (world units), as long as the synthetic teacher's longest true strand
(:func:`panohair.teachers.synthetic.trace_strands`): tight curls spend their length in turns, and
at 0.7 (until stop 46) a third of seed 1008's strands ended at the cap, not at their tips. The
cap still binds there: 32 % of 1008's true strands reach the teacher's own 1.0 (1006: 4 %), so
both sides of the lengths figure are cut at the same length."""

RISE_RANGE = (0.45, 0.95)
"""The shares of the hair's local thickness (0: the scalp model, 1: the outer surface) between
which a strand's rise ends, drawn uniformly. The lowest layers lie along the scalp model and
furthest from the outer surface whose orientations, carried inward, the strands follow; there
that field departs most from the truth. From 15–85 % to 30–90 % (the seventh student, seeds
1000–1019, its scalp model then placed by the universal fit alone, 6.4 mm RMS from the true
heads) the strands entering the true head past their rise went from 10.2 % to 6.3 % and their
angle to the true field from 25.8° to 25.0°. From 30–90 % to 45–95 % (stop 46: the sixteenth,
seeds 1000–1009, the scalp model fitted on the teacher's surface to within a millimetre) the
angle went from 25.7° to 24.1°, lengths within 20 % of the true ones from 61 % to 64 % and the
strands entering the head from 0.2 % to 0.1 %, for 0.1 point more of their points past the
true hair (docs/method.md, "Strands"). Every strand still crosses the lower layers in its rise."""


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
    ((..., n_points, 3), lengths (...)); a single point (S = 1) is a strand of length 0."""
    if poly.shape[-2] < 2:
        poly = torch.cat((poly, poly), -2)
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


def hair_thickness(volume: GridField, roots: Tensor, normals: Tensor, reach: float = 0.08) -> Tensor:
    """Distance (R,) from each root (R, 3) along its normal (R, 3) to where it leaves the hair
    volume, looked for up to ``reach``: the thickness a strand's rise is a share of."""
    h = volume.spacing
    k = max(2, int(math.ceil(reach / h)))
    steps = h * torch.arange(1, k + 1, dtype=roots.dtype, device=roots.device)
    pts = roots[:, None] + steps[None, :, None] * normals[:, None]
    out = volume(pts.reshape(-1, 3)).reshape(pts.shape[:2]) > 0
    first = torch.where(out.any(1), out.float().argmax(1), torch.full_like(out[:, 0], k - 1, dtype=torch.long))
    return steps[first] - h


def check_divert_options(max_divert: float | None, divert_turn_limit: float | None) -> None:
    """InputError unless ``max_divert`` (if given) is an angle in (0°, 180°) and
    ``divert_turn_limit`` (if given) is positive and comes with ``max_divert``, whose stop it limits."""
    from panohair.errors import require

    require(max_divert is None or 0.0 < max_divert < 180.0,
            f"max divert {max_divert}: need an angle between 0 and 180 degrees")
    require(divert_turn_limit is None or (max_divert is not None and divert_turn_limit > 0.0),
            f"divert turn limit {divert_turn_limit}: needs a max divert and a positive limit")


@torch.no_grad()
def grow_strands(roots: Tensor, normals: Tensor, volume: GridField, orientation: OrientationField,
                 surface: GridField | None = None, n_points: int = 100, step: float = 0.002,
                 max_length: float = MAX_LENGTH, rise_range: tuple[float, float] = RISE_RANGE,
                 min_progress: float = 0.5, seed: int = 0,
                 max_divert: float | None = None,
                 divert_turn_limit: float | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Strands (R, n_points, 3) from roots (R, 3) with outward scalp normals (R, 3), their lengths
    (R,) and the length of their first part (R,), the rise from the scalp along the normal (the
    hair-like part, which follows the field, starts there).

    Hair lies in layers parallel to its outer surface: each strand rises from its root along the
    scalp normal to a random share (``rise_range``) of the hair's local thickness, then keeps
    that distance to the outer surface (``surface``: the unsigned distance to the head-and-hair
    surface; one Newton step per step) while it follows the field. Without ``surface`` it keeps
    its start height only through the volume's pull-back. ``min_progress``: the share of a step a
    pulled-back point must still advance for the strand to go on. ``max_divert`` (degrees; None:
    never): also stop a strand where keeping its depth turns the step further than this from the
    field, as the synthetic teacher's tracer does at 25° (stop 49, not kept: at 25° and 40° the
    lengths on the exact fields of seeds 1000–1002 moved by −1.6 and +1.0 points, docs/known_limits.md).
    ``divert_turn_limit`` (degrees per cm; None: no limit) applies that stop only to a strand whose
    mean turning so far is below it: where the field curls, keeping a depth diverts steps all
    along the strand (the field turns with depth there), so the stop would end curls early, while
    on straight hair a divert is where the layer meets the end of the hair (stop 53).
    """
    check_divert_options(max_divert, divert_turn_limit)
    r = roots.shape[0]
    g = torch.Generator(device="cpu").manual_seed(seed)
    thickness = hair_thickness(volume, roots, normals)
    frac = rise_range[0] + (rise_range[1] - rise_range[0]) * torch.rand(r, generator=g).to(roots)
    start = roots + (frac * thickness)[:, None] * normals
    keep_depth = surface(start) if surface is not None else None
    steps = max(2, int(math.ceil(max_length / step)))
    poly = roots.new_zeros(r, steps + 2, 3)
    poly[:, 0] = roots
    poly[:, 1] = start
    p = start.clone()
    heading = orientation(p, growth_hint(p))
    active = torch.ones(r, dtype=torch.bool, device=roots.device)
    turning = roots.new_zeros(r)  # radians turned so far (over i - 1 steps once step i is taken)
    limit = None if divert_turn_limit is None else math.radians(divert_turn_limit) * step / 0.01  # per step
    for i in range(2, steps + 2):
        if not active.any():
            poly[:, i:] = p[:, None]
            break
        idx = active.nonzero().squeeze(-1)
        pa, ha = p[idx], heading[idx]
        d1 = orientation(pa, ha)
        d2 = orientation(pa + 0.5 * step * d1, d1)
        nxt = pa + step * d2
        if keep_depth is not None:
            d = surface(nxt) - keep_depth[idx]
            grad = surface.gradient(nxt)
            g2 = grad.pow(2).sum(-1)
            # |∇d| well below 1 is a ridge of the distance (two sheets of surface equally far):
            # a Newton step there jumps, so the strand keeps its heading instead
            fix = torch.where(g2 > RIDGE_GRADIENT ** 2, d / g2.clamp_min(1e-6), torch.zeros_like(d))
            nxt = nxt - fix[:, None] * grad
        diverted = (F.cosine_similarity(nxt - pa, d2, dim=-1) < math.cos(math.radians(max_divert))
                    if max_divert is not None else None)
        gv = volume(nxt)
        out = gv > 0
        if out.any():
            grad = volume.gradient(nxt[out])
            # one Newton step onto the boundary, then a tenth of a voxel inward
            fix = (gv[out] + 0.1 * volume.spacing) / grad.pow(2).sum(-1).clamp_min(1e-12)
            nxt[out] = nxt[out] - fix[:, None] * grad
        moved = nxt - pa
        advance = (moved * ha).sum(-1)
        cos_turn = F.cosine_similarity(moved, ha, dim=-1)
        turned = cos_turn < math.cos(math.radians(60.0))
        stop = (volume(nxt) > 0) | (advance < min_progress * step) | turned
        if diverted is not None:
            if limit is not None:  # this step's turn included
                turning[idx] += torch.acos(cos_turn.clamp(-1.0, 1.0))
                diverted = diverted & (turning[idx] < limit * (i - 1))
            stop = stop | diverted
        keep = ~stop
        p[idx] = torch.where(keep[:, None], nxt, pa)
        heading[idx] = torch.where(keep[:, None], F.normalize(moved, dim=-1), ha)
        active[idx[stop]] = False
        poly[:, i] = p
    points, lengths = resample_polylines(poly, n_points)
    return points, lengths, (start - roots).norm(dim=-1)
