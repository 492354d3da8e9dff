"""Vectorised optimisation of all strand points after growth.

What we keep from NeuralHaircut's strand stage, and why: its *volume* term (points outside the hair
volume are penalised, squared, root excluded) and its *orientation* term (1 − |cos| between a
segment and the field, applied near the visible outer surface, where the orientations were
observed). What we drop: the strand prior (a SIREN decoder over a scalp texture, with a diffusion
prior) and the rasterised silhouette/colour terms — the paper drops the raster terms too, and our
points start from strands already grown along the field, so a prior has nothing left to regularise
that a smoothness and a segment-length term do not. The strands' own terms keep them hair-like:

    L = λ_o · mean_near-surface (1 − |cos(p_{i+1} − p_i, o(p_i))|)
      + λ_v · mean relu(G_h(p_i) + margin)² / h²               (inside the volume; outside the head)
      + λ_s · mean ‖p_{i+1} − 2 p_i + p_{i−1}‖² / ℓ²            (smooth)
      + λ_l · mean (‖p_{i+1} − p_i‖ / ℓ − 1)²                    (constant segment length ℓ)

with ℓ each strand's length after growth / (L − 1), h the volume's voxel and the root p_0 fixed.
G_h includes the head model (G_h = max(…, −s_head)), so "inside the volume" is also "outside the
head". Adam on all points at once (one autograd graph per chunk of strands).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.optim.adam import adam

from panohair.strands.fields import GridField, OrientationField

__all__ = ["StrandLossWeights", "optimize_strands", "orientation_targets", "strand_losses"]


@dataclass
class StrandLossWeights:
    orientation: float = 1.0
    volume: float = 1.0
    smooth: float = 0.5
    length: float = 1.0
    near_surface: float = 0.02
    """Distance (world units) from the outer surface within which the orientation term applies."""
    margin: float = 0.0
    """How far inside the volume points are pushed (world units)."""


def strand_losses(points: Tensor, seg_length: Tensor, volume: GridField, targets: Tensor, near: Tensor,
                  w: StrandLossWeights, whole: tuple[int, float] | None = None) -> dict[str, Tensor]:
    """Each term of L (module docstring) for strands points (R, L, 3) with target segment lengths
    seg_length (R,), target directions targets (R, L − 1, 3) at the segments and the
    near-surface mask near (R, L − 1) (see :func:`orientation_targets`).

    whole: (strands, near segments) of the whole set when these R strands are one chunk of it: each
    term is then this chunk's share of the whole set's mean, so the chunks' terms add up to it.
    """
    r, n = points.shape[:2]
    strands, near_count = (r, float(near.sum())) if whole is None else whole
    seg = points[:, 1:] - points[:, :-1]
    seg_norm = seg.norm(dim=-1)
    cos = (seg * targets).sum(-1).abs() / seg_norm.clamp_min(1e-12)  # targets are unit
    terms = {"orientation": ((1 - cos) * near).sum() / max(near_count, 1.0)}
    flat = points[:, 1:].reshape(-1, 3)
    with torch.no_grad():
        outside = torch.nonzero(volume(flat) + w.margin > 0).squeeze(-1)
    # relu(·)² has no value or gradient inside: differentiate the sampling only where it has
    # (the backward through the grid sampler over every point was a third of an iteration)
    g = volume(flat[outside])
    terms["volume"] = F.relu(g + w.margin).pow(2).sum() / (strands * (n - 1) * volume.spacing ** 2)
    ell = seg_length.clamp_min(1e-6)[:, None]
    bend = points[:, 2:] - 2 * points[:, 1:-1] + points[:, :-2]
    terms["smooth"] = (bend.pow(2).sum(-1) / ell ** 2).sum() / (strands * max(n - 2, 1))
    terms["length"] = (seg_norm / ell - 1).pow(2).sum() / (strands * (n - 1))
    return terms


@torch.no_grad()
def orientation_targets(points: Tensor, orientation: OrientationField, surface_distance: GridField | None,
                        w: StrandLossWeights) -> tuple[Tensor, Tensor]:
    """The field's direction at each segment's midpoint, signed like the segment (R, L − 1, 3), and
    the near-surface mask (R, L − 1) float."""
    seg = points[:, 1:] - points[:, :-1]
    mids = (0.5 * (points[:, 1:] + points[:, :-1])).reshape(-1, 3)
    o = orientation(mids, seg.reshape(-1, 3)).reshape(seg.shape)
    if surface_distance is None:
        near = torch.ones(seg.shape[:2], dtype=points.dtype, device=points.device)
    else:
        near = (surface_distance(mids) < w.near_surface).to(points.dtype).reshape(seg.shape[:2])
    return o, near


class FunctionalAdam:
    """torch's Adam (defaults: betas (0.9, 0.999), eps 1e-8, no weight decay) through its functional
    form ``torch.optim.adam.adam``: the same arithmetic as ``torch.optim.Adam`` on CPU (its
    single-tensor path), to the bit, without the optimizer class, whose first construction in a
    process imports ``torch._dynamo`` (1.5 s of a 30 s ``generate``, measured). params: leaf
    tensors; their ``.grad`` is read by :meth:`step` (None: that tensor is skipped)."""

    def __init__(self, params: list[Tensor], lr: float):
        self.params, self.lr = list(params), float(lr)
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self.steps = [torch.zeros((), dtype=torch.float32) for _ in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        live = [i for i, p in enumerate(self.params) if p.grad is not None]

        def pick(tensors: list[Tensor]) -> list[Tensor]:
            return [tensors[i] for i in live]

        adam(pick(self.params), [self.params[i].grad for i in live], pick(self.exp_avg), pick(self.exp_avg_sq),
             [], pick(self.steps), foreach=False, capturable=False, differentiable=False, fused=None,
             grad_scale=None, found_inf=None, has_complex=False, amsgrad=False, beta1=0.9, beta2=0.999,
             lr=self.lr, weight_decay=0.0, eps=1e-8, maximize=False)


def optimize_strands(points: Tensor, volume: GridField, orientation: OrientationField,
                     surface_distance: GridField | None = None, iterations: int = 40, step_share: float = 0.01,
                     refresh: int = 10, weights: StrandLossWeights | None = None,
                     progress=None, chunk: int = 4096) -> tuple[Tensor, list[dict]]:
    """Optimised strands (R, L, 3) (root points unchanged) and the loss history per iteration.

    Adam moves each point by about ``step_share`` of its own strand's segment length per
    iteration: the free variables are the displacements in units of that length. (With one rate
    for all, set from the mean segment, Adam's normalised steps were a large share of a short
    strand's segments, and the smoothness and length terms — divided by ℓ² — grew every
    iteration: the total loss rose from 0.07 to 0.54 over 40 iterations on seed 1009.) Shares of
    0.003, 0.01 and 0.03 gave 31.0°, 30.7° and 30.6° to the true field (``benchmarks/strands.py``,
    seeds 1000–1004), the loss falling by 10–35 %; 0.03 also took the analytic hair cap's strands
    from 2.0° to 3.0° off its exact field (``tests/strands/test_grow.py``), so 0.01. The
    field's directions at the segments are re-read every ``refresh`` iterations (they change
    slowly with the points). ``chunk``: strands per autograd graph (the memory of one step is
    bounded by it; the result does not depend on it beyond rounding).
    """
    w = StrandLossWeights() if weights is None else weights
    if points.shape[0] == 0:
        return points.detach().clone(), []
    with torch.no_grad():
        seg_length = (points[:, 1:] - points[:, :-1]).norm(dim=-1).mean(1)
    root = points[:, :1].detach()
    start = points[:, 1:].detach()
    unit = seg_length.clamp_min(1e-6)[:, None, None]
    r = points.shape[0]
    parts = [slice(i, min(i + chunk, r)) for i in range(0, r, max(chunk, 1))]
    # One leaf per chunk: Adam is elementwise and strands do not interact, so this is the same
    # optimisation as one tensor, with each chunk's graph built, used and freed in turn
    shifts = [torch.zeros_like(start[p], requires_grad=True) for p in parts]
    opt = FunctionalAdam(shifts, lr=step_share)

    def current() -> Tensor:
        return torch.cat([root, torch.cat([start[p] + unit[p] * d for p, d in zip(parts, shifts)])], 1)

    history = []
    targets = near = None
    for it in range(iterations):
        if it % max(refresh, 1) == 0:
            with torch.no_grad():
                targets, near = orientation_targets(current(), orientation, surface_distance, w)
            whole = (r, float(near.sum()))
        opt.zero_grad()
        totals: dict[str, float] = {}
        for p, shift in zip(parts, shifts):
            pts = torch.cat([root[p], start[p] + unit[p] * shift], 1)
            terms = strand_losses(pts, seg_length[p], volume, targets[p], near[p], w, whole)
            sum(getattr(w, k) * v for k, v in terms.items()).backward()
            for k, v in terms.items():
                totals[k] = totals.get(k, 0.0) + float(v.detach())
        opt.step()
        history.append(totals | {"loss": sum(getattr(w, k) * v for k, v in totals.items())})
        if progress is not None:
            progress(it + 1, iterations)
    with torch.no_grad():
        return current(), history
