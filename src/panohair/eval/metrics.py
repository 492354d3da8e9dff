"""The evaluation metrics: one definition used by ``panohair eval``, the tests and benchmarks.

- Hair IoU (:func:`hair_iou`): student's projected hair mask vs the teacher's, per view, then the
  mean over views.
- L_proj in radians (:func:`projection_error`): the π-ambiguous angle
  (:func:`panohair.geometry.projection.orientation_error`) between the student's projected 2D
  orientation and the teacher's Gabor orientation, on hair pixels whose Gabor confidence is above
  :data:`panohair.supervision.gabor.CONFIDENCE_THRESHOLD` and where the prediction is valid.
  The reported figure is POOLED: the mean over all selected pixels of all views (views with more
  hair pixels weigh more). :func:`projection_error_per_view` gives the per-view means and their
  unweighted mean; :func:`projection_error_terms` gives sums and counts for accumulating the
  pooled figure over batches.
- L_tan (:func:`tangential_error`): mean |ô · n̂| over student surface points labelled hair
  (0 = tangential, 1 = along the normal).
- Angle3D in degrees (:func:`angle3d_deg`; synthetic teacher only): mean sign-free angle
  arccos|ô · ô_true| on hair surface points, in [0°, 90°].
- Chamfer in world units (:func:`chamfer`; synthetic only): mean nearest-neighbour Euclidean
  distance (not squared) in each direction between the student's and the teacher's surface
  samples, and the mean of the two directions.

Inputs are tensors on any device (Chamfer also takes NumPy arrays); scalar results are Python
floats, per-element results tensors on the input's device. Metrics are not differentiable and are
computed under ``torch.no_grad``. Masks may be bool or float: a float mask counts as set where it
is above the given threshold (0.5). Shape errors raise ValueError (programming errors, not user
input). A mean over an empty selection is NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from panohair.geometry.projection import orientation_error
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD

__all__ = [
    "EvalFigures",
    "angle3d_deg",
    "angle3d_per_point_deg",
    "chamfer",
    "hair_iou",
    "markdown_table",
    "projection_error",
    "projection_error_per_view",
    "projection_error_terms",
    "tangential_cosines",
    "tangential_error",
]

_MASK_THRESHOLD = 0.5


def _check_shape(name: str, t: Tensor, shape: torch.Size | tuple, ndim: int) -> None:
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.ndim != ndim or tuple(t.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(t.shape)}")


def _as_bool(mask: Tensor, threshold: float = _MASK_THRESHOLD) -> Tensor:
    """Bool masks as they are; numeric masks set where > threshold."""
    return mask if mask.dtype == torch.bool else mask > threshold


# --------------------------------------------------------------------------------------------
# Hair IoU
# --------------------------------------------------------------------------------------------

@torch.no_grad()
def hair_iou(
    pred_mask: Tensor, target_mask: Tensor, threshold: float = 0.5
) -> tuple[Tensor, float]:
    """Per-view intersection over union of two hair masks.

    pred_mask, target_mask: (N, H, W), bool or float (e.g. probabilities); float masks are
    binarised with ``> threshold`` (both of them). Returns (iou (N,) float32, mean over the N
    views as a float). A view where both masks are empty has IoU 1 (both agree that there is no
    hair); one empty and the other not gives 0.
    """
    if pred_mask.ndim != 3:
        raise ValueError(f"pred_mask must have shape (N, H, W), got {tuple(pred_mask.shape)}")
    _check_shape("target_mask", target_mask, pred_mask.shape, 3)
    if pred_mask.shape[0] == 0:
        raise ValueError("hair_iou needs at least one view")
    p = _as_bool(pred_mask, threshold)
    t = _as_bool(target_mask.to(pred_mask.device), threshold)
    inter = (p & t).sum(dim=(1, 2))
    union = (p | t).sum(dim=(1, 2))
    iou = torch.where(union > 0, inter.double() / union.clamp_min(1).double(),
                      torch.ones_like(union, dtype=torch.float64))
    return iou.float(), float(iou.mean())


# --------------------------------------------------------------------------------------------
# L_proj
# --------------------------------------------------------------------------------------------

@torch.no_grad()
def projection_error_terms(
    pred_theta: Tensor,
    gabor_theta: Tensor,
    gabor_confidence: Tensor,
    hair_mask: Tensor,
    pred_valid: Tensor | None = None,
    threshold: float = CONFIDENCE_THRESHOLD,
) -> tuple[Tensor, Tensor]:
    """Per-view sums and counts behind L_proj, for accumulating over batches.

    pred_theta, gabor_theta: (N, H, W) angles in radians (any range; the error is π-periodic);
    gabor_confidence: (N, H, W) in [0, 1]; hair_mask: (N, H, W) the teacher's hair mask (bool, or
    float set where > 0.5); pred_valid: (N, H, W) bool/float where the student's projected
    orientation exists (e.g. surface coverage and a non-degenerate projection), None = everywhere.
    A pixel counts when hair_mask & (confidence > threshold) & pred_valid.
    Returns (error_sum (N,) float64 radians, count (N,) int64). Pooled L_proj over any set of
    views = Σ error_sum / Σ count.
    """
    if pred_theta.ndim != 3:
        raise ValueError(f"pred_theta must have shape (N, H, W), got {tuple(pred_theta.shape)}")
    shape = pred_theta.shape
    _check_shape("gabor_theta", gabor_theta, shape, 3)
    _check_shape("gabor_confidence", gabor_confidence, shape, 3)
    _check_shape("hair_mask", hair_mask, shape, 3)
    dev = pred_theta.device
    select = _as_bool(hair_mask.to(dev)) & (gabor_confidence.to(dev) > threshold)
    if pred_valid is not None:
        _check_shape("pred_valid", pred_valid, shape, 3)
        select = select & _as_bool(pred_valid.to(dev))
    err = orientation_error(pred_theta.double(), gabor_theta.to(dev).double())
    select = select & torch.isfinite(err)
    err = torch.where(select, err, torch.zeros_like(err))
    return err.sum(dim=(1, 2)), select.sum(dim=(1, 2))


def projection_error(
    pred_theta: Tensor,
    gabor_theta: Tensor,
    gabor_confidence: Tensor,
    hair_mask: Tensor,
    pred_valid: Tensor | None = None,
    threshold: float = CONFIDENCE_THRESHOLD,
) -> float:
    """L_proj in radians, POOLED: the mean error over all selected pixels of all N views.

    Arguments as :func:`projection_error_terms` (all (N, H, W)). Values in [0, π/2]; NaN when no
    pixel is selected. This is the figure we report (the paper's Table 1 metric).
    """
    s, c = projection_error_terms(pred_theta, gabor_theta, gabor_confidence, hair_mask,
                                  pred_valid, threshold)
    total = int(c.sum())
    return float(s.sum()) / total if total > 0 else math.nan


def projection_error_per_view(
    pred_theta: Tensor,
    gabor_theta: Tensor,
    gabor_confidence: Tensor,
    hair_mask: Tensor,
    pred_valid: Tensor | None = None,
    threshold: float = CONFIDENCE_THRESHOLD,
) -> tuple[Tensor, float]:
    """L_proj per view: (per-view mean error (N,) float32, NaN for views without selected
    pixels; the unweighted mean over the views that have pixels, NaN if none do).

    Arguments as :func:`projection_error_terms`. Unlike :func:`projection_error` every view
    weighs the same regardless of its number of hair pixels.
    """
    s, c = projection_error_terms(pred_theta, gabor_theta, gabor_confidence, hair_mask,
                                  pred_valid, threshold)
    per_view = torch.where(c > 0, s / c.clamp_min(1), torch.full_like(s, math.nan))
    has = c > 0
    mean = float(per_view[has].mean()) if bool(has.any()) else math.nan
    return per_view.float(), mean


# --------------------------------------------------------------------------------------------
# 3D: L_tan, Angle3D
# --------------------------------------------------------------------------------------------

def _unit_rows(v: Tensor) -> tuple[Tensor, Tensor]:
    """Rows normalised in float64, and a bool (M,) that is False for zero or non-finite rows."""
    v = v.double()
    n = v.norm(dim=-1)
    ok = torch.isfinite(n) & (n > 0)
    return v / torch.where(ok, n, torch.ones_like(n)).unsqueeze(-1), ok


def _check_rows(name: str, t: Tensor, m: int | None = None) -> int:
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.ndim != 2 or t.shape[1] != 3 or (m is not None and t.shape[0] != m):
        want = "(M, 3)" if m is None else f"({m}, 3)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    return t.shape[0]


def _weighted_mean(values: Tensor, ok: Tensor, weight: Tensor | None) -> float:
    w = ok.double()
    if weight is not None:
        if weight.ndim != 1 or weight.shape[0] != values.shape[0]:
            raise ValueError(f"weight must have shape ({values.shape[0]},), got "
                             f"{tuple(weight.shape)}")
        wt = weight.to(values.device).double()
        if bool((wt < 0).any()):
            raise ValueError("weights must be non-negative")
        w = w * wt
    total = float(w.sum())
    if total <= 0:
        return math.nan
    return float((torch.where(w > 0, values, torch.zeros_like(values)) * w).sum()) / total


@torch.no_grad()
def tangential_cosines(orientation: Tensor, normal: Tensor) -> tuple[Tensor, Tensor]:
    """|ô · n̂| per point (M,) float64 in [0, 1], and validity (M,) bool (False where either
    vector has zero length or is not finite; the value there is 0).

    orientation, normal: (M, 3); both are normalised here (any length, any sign).
    """
    m = _check_rows("orientation", orientation)
    _check_rows("normal", normal, m)
    o, ok_o = _unit_rows(orientation)
    n, ok_n = _unit_rows(normal.to(orientation.device))
    ok = ok_o & ok_n
    cos = (o * n).sum(-1).abs().clamp(max=1.0)
    return torch.where(ok, cos, torch.zeros_like(cos)), ok


def tangential_error(
    orientation: Tensor, normal: Tensor, hair_weight: Tensor | None = None
) -> float:
    """L_tan: mean |ô · n̂| over surface points, weighted by ``hair_weight``.

    orientation: (M, 3) the student's 3D orientations at surface points; normal: (M, 3) surface
    normals there (e.g. ∇s; any length); hair_weight: (M,) non-negative weights or a bool hair
    label (None = all points). Both vectors are normalised; points where either is zero or not
    finite are left out. Returns Σ w |ô·n̂| / Σ w in [0, 1] (0 = tangential), NaN if Σ w = 0.
    """
    cos, ok = tangential_cosines(orientation, normal)
    return _weighted_mean(cos, ok, hair_weight)


@torch.no_grad()
def angle3d_per_point_deg(orientation: Tensor, orientation_true: Tensor) -> tuple[Tensor, Tensor]:
    """Sign-free angle per point (M,) float64 in degrees, [0, 90], and validity (M,) bool.

    orientation, orientation_true: (M, 3), any length and sign (o and −o are the same line).
    Computed as atan2(‖ô × ô_t‖, |ô · ô_t|), which equals arccos(clamp(|ô · ô_t|, 0, 1)) but
    stays accurate near 0°. Points with a zero or non-finite vector are invalid (value 0).
    """
    m = _check_rows("orientation", orientation)
    _check_rows("orientation_true", orientation_true, m)
    a, ok_a = _unit_rows(orientation)
    b, ok_b = _unit_rows(orientation_true.to(orientation.device))
    ok = ok_a & ok_b
    ang = torch.atan2(torch.linalg.cross(a, b, dim=-1).norm(dim=-1), (a * b).sum(-1).abs())
    deg = torch.rad2deg(ang).clamp(0.0, 90.0)
    return torch.where(ok, deg, torch.zeros_like(deg)), ok


def angle3d_deg(
    orientation: Tensor, orientation_true: Tensor, weight: Tensor | None = None
) -> float:
    """Angle3D: mean sign-free angle arccos|ô · ô_true| in degrees, weighted by ``weight``.

    orientation: (M, 3) predicted; orientation_true: (M, 3) ground truth (synthetic teacher);
    weight: (M,) non-negative or bool (e.g. hair label), None = all points. Returns a float in
    [0, 90]; NaN if no point has weight.
    """
    deg, ok = angle3d_per_point_deg(orientation, orientation_true)
    return _weighted_mean(deg, ok, weight)


# --------------------------------------------------------------------------------------------
# Chamfer
# --------------------------------------------------------------------------------------------

def _points_np(name: str, pts) -> np.ndarray:
    if isinstance(pts, Tensor):
        pts = pts.detach().to("cpu").double().numpy()
    a = np.asarray(pts, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (K, 3), got {a.shape}")
    if a.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains non-finite coordinates")
    return a


def chamfer(points_a, points_b, workers: int = 1) -> dict[str, float]:
    """Chamfer distance between two point sets, in world units (PanoHead's world frame).

    points_a: (A, 3), points_b: (B, 3), tensors or NumPy arrays (any float dtype; computed in
    float64). Returns {"a_to_b": mean over a of the Euclidean distance to its nearest b,
    "b_to_a": the converse, "chamfer": (a_to_b + b_to_a) / 2}. Distances are not squared.
    Nearest neighbours by ``scipy.spatial.cKDTree``; ``workers`` as its ``query`` (−1 = all
    cores).
    """
    a = _points_np("points_a", points_a)
    b = _points_np("points_b", points_b)
    d_ab, _ = cKDTree(b).query(a, k=1, workers=workers)
    d_ba, _ = cKDTree(a).query(b, k=1, workers=workers)
    ab, ba = float(np.mean(d_ab)), float(np.mean(d_ba))
    return {"a_to_b": ab, "b_to_a": ba, "chamfer": 0.5 * (ab + ba)}


# --------------------------------------------------------------------------------------------
# Figures and the table
# --------------------------------------------------------------------------------------------

@dataclass
class EvalFigures:
    """The reported figures of one model/setting; None = not measured (e.g. Angle3D and Chamfer
    need the synthetic teacher's ground truth).

    iou: mean hair IoU over views (higher is better); l_proj: pooled L_proj in radians; l_tan:
    L_tan (unitless, |cos|); angle3d: degrees; chamfer: world units (the last four: lower is
    better).
    """

    iou: float | None = None
    l_proj: float | None = None
    l_tan: float | None = None
    angle3d: float | None = None
    chamfer: float | None = None

    def to_dict(self) -> dict[str, float | None]:
        """{field: float or None}, JSON-ready (NaN becomes None)."""
        return {k: (None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v))
                for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, float | None]) -> EvalFigures:
        """Inverse of :meth:`to_dict` (unknown keys are ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: (None if v is None else float(v)) for k, v in d.items() if k in names})

    @staticmethod
    def markdown_table(rows: Mapping[str, EvalFigures], digits: int = 3) -> str:
        """Same as the module-level :func:`markdown_table`."""
        return markdown_table(rows, digits=digits)


#: (field, column header, higher is better)
_COLUMNS = [
    ("iou", "Hair Seg. (IoU) ↑", True),
    ("l_proj", "Orient. Error L_proj (rad) ↓", False),
    ("l_tan", "L_tan ↓", False),
    ("angle3d", "Angle3D (°) ↓", False),
    ("chamfer", "Chamfer ↓", False),
]


def markdown_table(rows: Mapping[str, EvalFigures], digits: int = 3) -> str:
    """A Markdown table like the paper's Table 1: one row per model, best value per column in bold.

    rows: {model name: EvalFigures}, in display order. Columns that no row measured are left out;
    an unmeasured cell is "–". Values are printed with ``digits`` decimals; bold marks the best
    value when at least two rows have one (ties all bold). Returns the table, newline-terminated.
    """
    def value(f: EvalFigures, name: str) -> float | None:
        v = getattr(f, name)
        return None if v is None or math.isnan(v) else float(v)

    cols = [c for c in _COLUMNS if any(value(f, c[0]) is not None for f in rows.values())]
    lines = ["| Model | " + " | ".join(c[1] for c in cols) + " |",
             "|:--|" + "".join("--:|" for _ in cols)]
    best: dict[str, float] = {}
    for name, _, higher in cols:
        vals = [round(v, digits) for f in rows.values() if (v := value(f, name)) is not None]
        if len(vals) >= 2:
            best[name] = max(vals) if higher else min(vals)
    for label, f in rows.items():
        cells = []
        for name, _, _ in cols:
            v = value(f, name)
            if v is None:
                cells.append("–")
                continue
            text = f"{v:.{digits}f}"
            cells.append(f"**{text}**" if name in best and round(v, digits) == best[name] else text)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------
# Gabor fidelity (synthetic teacher: Gabor map vs. the true projected orientation)
# --------------------------------------------------------------------------------------------

MIN_LINE_WEIGHT = 0.2
"""Plücker weight sin γ below which a true 2D orientation is too foreshortened to compare."""


@torch.no_grad()
def gabor_fidelity(gabor_theta: Tensor, gabor_confidence: Tensor, true_theta: Tensor,
                   true_weight: Tensor, hair_mask: Tensor,
                   threshold: float = CONFIDENCE_THRESHOLD) -> tuple[Tensor, Tensor]:
    """Angle between the Gabor map and the true 2D orientation on confident hair pixels.

    All inputs (N, H, W): Gabor angle and confidence, the true projected angle and its Plücker
    weight sin γ, the hair mask (> 0.5 is hair). A pixel is compared when it is hair, its Gabor
    confidence is above ``threshold`` and sin γ > :data:`MIN_LINE_WEIGHT`.
    Returns (errors in degrees (P,) over the compared pixels, the selection mask (N, H, W)).
    """
    select = (hair_mask > 0.5) & (gabor_confidence > threshold) & (true_weight > MIN_LINE_WEIGHT)
    err = torch.rad2deg(orientation_error(gabor_theta[select], true_theta[select]))
    return err, select
