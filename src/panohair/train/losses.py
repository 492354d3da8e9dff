"""The PanoHair training losses (paper Eq. 4 and supplement "Loss Functions"), as pure functions.

    L = λ1·δ(t)·‖D − D̂‖₁ + λ2·‖I⁺ − Î‖² + λ3·BCE(I_M, M̂_2D) + λ4·L_tan + λ5·L_proj  (+ λ_eik·L_eik)

Every term is a mean (weighted where a weight/mask is given), so the λ's of the paper apply to
per-element averages and do not depend on batch or image size. The eikonal term is ours (see
:class:`LossWeights`). Each function states its shapes; weights and masks are never
differentiated (they come from the teacher or from discrete tests).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.geometry.cameras import camera_centers
from panohair.geometry.projection import (
    inside_image,
    orientation_error,
    project_orientations,
    project_points,
    sample_image,
)

__all__ = [
    "TERM_NAMES",
    "LossWeights",
    "density_l1",
    "density_schedule",
    "eikonal_loss",
    "hair_bce",
    "image_mse",
    "normal_loss",
    "occupancy_bce",
    "projection_loss",
    "tangential_loss",
    "total_loss",
    "weighted_terms",
]

TERM_NAMES = ("density", "occupancy", "image", "hair", "tangential", "projection", "eikonal", "normal")
"""The loss-term names :func:`total_loss` accepts."""


@dataclass
class LossWeights:
    """Loss weights (paper supplement: λ1 = 1e-4 decaying to 0 after 20k iterations, λ2 = 1,
    λ3 = 10, λ4 = λ5 = 10).

    density: λ1, multiplied by δ(step) (:func:`density_schedule`) with ``density_decay_end``
        the iteration at which δ reaches 0.
    image: λ2 (image MSE). hair: λ3 (hair BCE). tangential: λ4 (L_tan). projection: λ5 (L_proj).
    eikonal: our addition, not in the paper. The paper's SDF is only shaped by rendering losses,
        which constrain the zero level set through density but not the distance away from it.
        E[(|∇s| − 1)²] keeps s a distance function, so that (a) the zero level set is a clean,
        single surface for marching cubes and the first-sign-change surface points are well
        bracketed, (b) ∇s/|∇s| in L_tan is a meaningful normal (not noise from a flat or folded
        field), and (c) β keeps its meaning as a length scale in SDF2Dens. The weight is 0.01,
        a tenth of the usual VolSDF/NeuS weight, because it competes with the occupancy term for
        the geometry: from the same checkpoint, 240 geometry warm-up steps reached an occupancy
        IoU of 0.79 with 0.1 and 0.86 with 0.01 (mean of seeds 1000–1002); the price is a steeper
        field near the surface (median |∇s| 1.7 where |s| < 0.03), which β absorbs in rendering
        and normalising absorbs in the normals. Set 0 for the paper's exact loss.
    normal: our addition (:func:`normal_loss`, geometry warm-up only), 0 by default: the SDF's
        normal against the teacher's near its surface. The occupancy term places the surface but
        only constrains its slope through the signs around it: the tenth student's normals at the
        teacher's hair surface are 14.0° off (benchmarks/surface_error.py, seeds 1000–1004), which
        alone makes L_tan of the *true* orientations 0.147 on its surface, above the target 0.10.
    """

    density: float = 1e-4
    density_decay_end: int = 20000
    image: float = 1.0
    hair: float = 10.0
    tangential: float = 10.0
    projection: float = 10.0
    eikonal: float = 0.01
    occupancy: float = 1.0
    normal: float = 0.0


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------

def _weighted_mean(x: Tensor, weight: Tensor | None) -> Tensor:
    """Σ w·x / Σ w (plain mean when weight is None); 0 (attached to x's graph) when empty or
    when Σ w = 0. weight: broadcastable to x, non-negative, not differentiated."""
    if x.numel() == 0:
        return x.sum() * 0.0
    if weight is None:
        return x.mean()
    w = weight.detach().to(dtype=x.dtype, device=x.device).expand_as(x)
    den = w.sum()
    # Not a tiny floor for the denominator: its inverse times a loss weight overflows to inf in
    # the backward pass, and inf · 0 is NaN (see projection_loss).
    return (w * x).sum() / torch.where(den > 0, den, torch.ones_like(den))


def _safe_norm(v: Tensor, dim: int = -1, keepdim: bool = False) -> Tensor:
    """‖v‖ with a finite (zero) gradient at v = 0."""
    return (v * v).sum(dim=dim, keepdim=keepdim).clamp_min(torch.finfo(v.dtype).tiny).sqrt()


# --------------------------------------------------------------------------------------------
# Schedule
# --------------------------------------------------------------------------------------------

def density_schedule(step: float, end: float) -> float:
    """δ(t) of paper Eq. 4: 1 at t = 0, decaying to 0 at t = ``end`` and 0 afterwards.

    We use a half-cosine, δ(t) = ½·(1 + cos(π·t/end)) for 0 ≤ t < end: it keeps nearly the full
    weight during the first iterations (when the density prior matters most: it moves the initial
    sphere onto the teacher's head) and reaches 0 with zero slope, so switching the term off
    causes no kink in the loss. δ = 1 for t < 0; ``end`` ≤ 0 means no density loss (δ = 0 for
    t ≥ 0).
    """
    t = float(step)
    if t < 0:
        return 1.0
    if end <= 0 or t >= end:
        return 0.0
    return 0.5 * (1.0 + math.cos(math.pi * t / float(end)))


# --------------------------------------------------------------------------------------------
# Distillation terms
# --------------------------------------------------------------------------------------------

def density_l1(pred_density: Tensor, teacher_density: Tensor, mask: Tensor | None = None) -> Tensor:
    """Density loss ‖D − D̂‖₁ (paper Eq. 4, λ1 term; δ(t) is applied by :func:`total_loss`).

    pred_density: (...) the student's σ = SDF2Dens(s) at sample points; teacher_density: (...)
    the teacher's σ at the same points; mask: optional (...) weights (broadcastable). Returns the
    (weighted) mean absolute difference, a scalar.
    """
    if pred_density.shape != teacher_density.shape:
        raise ValueError(
            f"density shapes differ: {tuple(pred_density.shape)} vs {tuple(teacher_density.shape)}"
        )
    diff = (pred_density - teacher_density.to(pred_density)).abs()
    return _weighted_mean(diff, mask)


def image_mse(pred: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
    """Image reconstruction loss ‖I⁺ − Î‖² (paper Eq. 4, λ2 term).

    pred: (N, 3, h, w) the student's rendered image Î; target: (N, 3, h, w) the teacher's I⁺ at the
    same resolution (downsample I⁺ first when rendering lower); weight: optional, broadcastable
    (e.g. (N, 1, h, w)). Returns the (weighted) mean of squared differences over all elements.
    """
    if pred.shape != target.shape:
        raise ValueError(f"image shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    return _weighted_mean((pred - target.to(pred)) ** 2, weight)


def hair_bce(
    pred: Tensor,
    target: Tensor,
    valid: Tensor | None = None,
    logits: bool = False,
    eps: float = 1e-6,
) -> Tensor:
    """Semantic loss BCE(I_M, M̂_2D) (paper Eq. 4, λ3 term).

    pred: (N, h, w) the student's projected hair map M̂_2D, probabilities in [0, 1] (``logits``
    False; clamped to [eps, 1 − eps] so that the loss and its gradient stay finite) or logits
    (``logits`` True; the exact, stable log-sigmoid form). target: (N, h, w) teacher hair mask I_M
    in [0, 1] (soft values allowed). valid: optional (N, h, w) weights/mask (e.g. pixels where the
    student has a surface point). Returns the (weighted) mean of
    −[y·log p + (1 − y)·log(1 − p)], a scalar. Any matching shapes work, not only (N, h, w).
    """
    if pred.shape != target.shape:
        raise ValueError(f"hair shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    y = target.to(pred)
    if logits:
        per = F.binary_cross_entropy_with_logits(pred, y, reduction="none")
    else:
        p = pred.clamp(eps, 1.0 - eps)
        per = -(y * torch.log(p) + (1.0 - y) * torch.log1p(-p))
    return _weighted_mean(per, valid)


# --------------------------------------------------------------------------------------------
# Orientation terms
# --------------------------------------------------------------------------------------------

def tangential_loss(orientation: Tensor, normal: Tensor, weight: Tensor | None = None) -> Tensor:
    """Tangential loss L_tan = (1/N) Σ |o_S · n_S|, n_S = ∇S/‖∇S‖ (supplement Eq. tanloss).

    orientation: (M, 3) (or (..., 3)) predicted orientations at surface points (normalised here
    too, so any length works); normal: (M, 3) SDF gradients there (normalised here; pass a
    detached gradient to train only the orientations, or one built with ``create_graph=True`` to
    let the loss shape the surface as well); weight: optional (M,) hair weights (e.g. the hair
    label/probability of each point, or a 0/1 hair mask). Returns Σ w·|ô·n̂| / Σ w, a scalar in
    [0, 1]: 0 for tangent orientations, 1 for normal ones. Sign-free in o and n.
    """
    if orientation.shape != normal.shape or orientation.shape[-1] != 3:
        raise ValueError(
            f"orientation and normal must both be (..., 3), got {tuple(orientation.shape)}, "
            f"{tuple(normal.shape)}"
        )
    o = orientation / _safe_norm(orientation, keepdim=True)
    n = normal.to(o) / _safe_norm(normal.to(o), keepdim=True)
    cos = (o * n).sum(-1).abs()
    return _weighted_mean(cos, weight)


def normal_loss(grad: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
    """Normal alignment (ours; see :class:`LossWeights`): mean 1 − cos(∇s, n_teacher).

    grad: (..., 3) the student's SDF gradients (built with ``create_graph=True``); target: (...,
    3) the teacher's outward normals there (any length; a zero row gives cos 0, so mask it with
    ``weight``); weight: optional (...) weights. Returns a scalar in [0, 2]: 0 where ∇s points
    along the teacher's normal. Signed: an inward-pointing gradient is the worst case, as it is a
    wrong inside/outside.
    """
    if grad.shape != target.shape or grad.shape[-1] != 3:
        raise ValueError(f"grad and target must both be (..., 3), got {tuple(grad.shape)}, {tuple(target.shape)}")
    cos = (grad * target.to(grad)).sum(-1) / (_safe_norm(grad) * _safe_norm(target.to(grad)))
    return _weighted_mean(1.0 - cos, weight)


OCCUPANCY_SCALE = 0.02
"""τ of :func:`occupancy_bce` (world units): the SDF distance over which the logistic turns."""


def occupancy_bce(sdf: Tensor, teacher_inside: Tensor, scale: float = OCCUPANCY_SCALE) -> Tensor:
    """Occupancy term (ours; see :class:`LossWeights`): mean BCE(sigmoid(−s/τ), inside).

    sdf: (...) the student's SDF at sample points; teacher_inside: (...) 1 where the teacher's
    density is above its surface density, else 0 (or soft values in [0, 1]). Returns a scalar,
    small when the signs agree by more than τ; for a wrong sign its gradient in s tends to 1/τ
    per point however far the surfaces are apart.
    """
    if sdf.shape != teacher_inside.shape:
        raise ValueError(f"sdf and teacher_inside shapes differ: {tuple(sdf.shape)} vs {tuple(teacher_inside.shape)}")
    return F.binary_cross_entropy_with_logits(-sdf / scale, teacher_inside.to(sdf))


def eikonal_loss(grad: Tensor, weight: Tensor | None = None) -> Tensor:
    """Eikonal regulariser E[(‖∇s‖ − 1)²] (ours; see :class:`LossWeights`).

    grad: (..., 3) SDF gradients (built with ``create_graph=True`` so the loss trains the SDF);
    weight: optional (...) weights. Returns a scalar; 0 for the gradient of a true distance
    function.
    """
    if grad.shape[-1] != 3:
        raise ValueError(f"grad must be (..., 3), got {tuple(grad.shape)}")
    return _weighted_mean((_safe_norm(grad) - 1.0) ** 2, weight)


def projection_loss(
    points: Tensor,
    orientations: Tensor,
    cameras: Tensor,
    gabor_theta: Tensor,
    gabor_weight: Tensor,
    visible_depth: Tensor | None = None,
    depth_tolerance: float = 0.01,
    min_line_weight: float = 0.05,
    single_view: bool = False,
    point_weight: Tensor | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Multi-view orientation projection loss L_proj (supplement Eq. orloss).

        L_proj = Σ_{i=0}^{k−1} [ Σ_p w_ip · e(θ̂_ip, ^iI_O(u_ip)) / Σ_p w_ip ]

    with e(a, b) = min(|a − b|, |a − b − π|, |a − b + π|) (:func:`orientation_error`).

    points: (M, 3) world surface points ^0x_S found in the first view (first SDF sign change);
    orientations: (M, 3) the student's orientations there (any length, any sign);
    cameras: (K, 25) the k views, view 0 first; gabor_theta: (K, S, S) each view's Gabor angle map
    I_O in [0, π) at resolution S (the resolution the points are projected at);
    gabor_weight: (K, S, S) ≥ 0 per-pixel weights (hair mask × [confidence > threshold], or soft
    weights); visible_depth: optional (K, S, S) each view's own first-hit depth map, as *distance
    along the ray from the camera centre* (what :class:`panohair.render.surface.SurfaceHit` ``t``
    and :class:`panohair.render.volume.RenderOutput` ``depth`` hold; +inf or a far value where no
    surface was hit); point_weight: optional (M,) ≥ 0 per-point weights (e.g. 0 for rays that
    missed, or the hair probability). single_view: use view 0 only (the paper's ablation).

    For each view i the points are projected with :func:`project_points` at resolution S, and
    θ̂_ip = :func:`project_orientations` (points, o, camera i) is the Plücker projection *with
    camera i* (the geometrically consistent reading, reference/hair_orientation.md §6). The
    target angle, pixel weight and visible depth are read at the point's pixel with NEAREST
    sampling (angles are never interpolated). A point p contributes to view i with weight

        w_ip = gabor_weight_i(u_ip) · point_weight_p · [inside image] · [sin γ_ip ≥ min_line_weight]
               · [‖p − C_i‖ ≤ visible_depth_i(u_ip) + depth_tolerance]

    — the last factor skips points occluded in view i (view i's visible surface is closer than the
    point); sin γ is the Plücker line weight (lines nearly through the camera centre project to an
    undefined angle). Weights are detached; the per-view weighted mean is 0 for a view with no
    valid point. The loss is differentiable (almost everywhere) w.r.t. orientations and points
    through θ̂ (pixel assignment is discrete).

    Returns (loss, stats): loss a scalar; stats (all detached, one entry per view used, so (1,)
    with ``single_view``): ``valid`` (K,) int64 number of points with w > 0, ``weight`` (K,) Σ w,
    ``error`` (K,) per-view weighted mean error (rad), ``occluded`` (K,) int64 number of points
    inside the image skipped by the depth test.
    """
    if points.ndim != 2 or points.shape[-1] != 3 or orientations.shape != points.shape:
        raise ValueError(
            f"points and orientations must both be (M, 3), got {tuple(points.shape)}, "
            f"{tuple(orientations.shape)}"
        )
    if cameras.ndim != 2 or cameras.shape[-1] != 25:
        raise ValueError(f"cameras must be (K, 25), got {tuple(cameras.shape)}")
    k = cameras.shape[0]
    if gabor_theta.ndim != 3 or gabor_theta.shape[0] != k or gabor_theta.shape[1] != gabor_theta.shape[2]:
        raise ValueError(f"gabor_theta must be (K={k}, S, S), got {tuple(gabor_theta.shape)}")
    s = gabor_theta.shape[-1]
    if gabor_weight.shape != gabor_theta.shape:
        raise ValueError(f"gabor_weight must be {tuple(gabor_theta.shape)}, got {tuple(gabor_weight.shape)}")
    if visible_depth is not None and visible_depth.shape != gabor_theta.shape:
        raise ValueError(f"visible_depth must be {tuple(gabor_theta.shape)}, got {tuple(visible_depth.shape)}")
    m = points.shape[0]
    if point_weight is not None and point_weight.shape != (m,):
        raise ValueError(f"point_weight must be (M={m},), got {tuple(point_weight.shape)}")

    if single_view:
        k = 1
        cameras, gabor_theta, gabor_weight = cameras[:1], gabor_theta[:1], gabor_weight[:1]
        if visible_depth is not None:
            visible_depth = visible_depth[:1]

    dtype, dev = points.dtype, points.device
    cams = cameras.to(dtype=dtype, device=dev)
    pts = points.unsqueeze(0).expand(k, m, 3)
    ori = orientations.to(points).unsqueeze(0).expand(k, m, 3)

    with torch.no_grad():
        uv, z = project_points(pts.detach(), cams, s)  # (K, M, 2), (K, M)
        inside = inside_image(uv, z, s)

        def _read(img: Tensor) -> Tensor:  # (K, S, S) → (K, M), nearest, 0 outside
            return sample_image(img.to(dtype=dtype, device=dev)[:, None], uv, mode="nearest")[..., 0]

        target = _read(gabor_theta)
        w = _read(gabor_weight).clamp_min(0.0) * inside.to(dtype)
        occluded = torch.zeros_like(inside)
        if visible_depth is not None:
            dist = torch.linalg.vector_norm(pts.detach() - camera_centers(cams)[:, None, :], dim=-1)
            vis = _read(visible_depth)
            occluded = inside & (dist > vis + depth_tolerance)
            w = w * (~occluded).to(dtype)
        if point_weight is not None:
            w = w * point_weight.detach().to(dtype=dtype, device=dev).clamp_min(0.0)[None]

    theta_hat, line_w = project_orientations(pts, ori, cams)  # (K, M)
    w = w * (line_w.detach() >= min_line_weight).to(dtype)
    err = orientation_error(theta_hat, target)  # (K, M)
    wsum = w.sum(-1)
    # A view with no valid point contributes 0. Its denominator is 1, not a tiny floor: 1/tiny
    # times a loss weight overflows to inf in the backward pass, and inf · (w = 0) is NaN.
    has = wsum > 0
    per_view = torch.where(has, (w * err).sum(-1) / torch.where(has, wsum, torch.ones_like(wsum)),
                           torch.zeros_like(wsum))
    loss = per_view.sum()
    stats = {
        "valid": (w > 0).sum(-1),
        "weight": wsum.detach(),
        "error": per_view.detach(),
        "occluded": occluded.sum(-1),
    }
    return loss, stats


# --------------------------------------------------------------------------------------------
# Total
# --------------------------------------------------------------------------------------------

def weighted_terms(
    terms: Mapping[str, Tensor], weights: LossWeights, step: int
) -> dict[str, Tensor]:
    """Each given term times its weight (density also × δ(step)); for logging and summing.

    terms: {name: scalar tensor} with names from :data:`TERM_NAMES` (any subset; an unknown name
    raises KeyError so that a typo cannot silently drop a loss). Returns {name: weighted scalar}.
    """
    out: dict[str, Tensor] = {}
    for name, value in terms.items():
        if name not in TERM_NAMES:
            raise KeyError(f"unknown loss term {name!r}; expected one of {TERM_NAMES}")
        lam = float(getattr(weights, name))
        if name in ("density", "occupancy"):
            lam *= density_schedule(step, weights.density_decay_end)
        out[name] = value * lam
    return out


def total_loss(terms: Mapping[str, Tensor], weights: LossWeights, step: int) -> Tensor:
    """Paper Eq. 4 (+ our eikonal and occupancy terms): Σ λ_name · term, with λ_density and
    λ_occupancy × δ(step).

    terms: {name: scalar tensor} (any subset of :data:`TERM_NAMES`; missing terms count 0);
    weights: :class:`LossWeights`; step: the training iteration t. Returns a scalar tensor (a
    float32 zero when no term is given).
    """
    parts = weighted_terms(terms, weights, step)
    if not parts:
        return torch.zeros(())
    total = None
    for v in parts.values():
        total = v if total is None else total + v
    return total
