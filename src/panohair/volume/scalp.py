"""Scalp models: the head under the hair, placed in the teacher's frame.

The hair's outer surface comes from the student; the inner boundary of the hair volume (the scalp)
is hidden under it. As in the paper, a head model is placed by a *universal fit* — one scale s_f
and translation t_f, the same for every generated head — which works because the generator keeps
every head in the same pose and bounds (a structured representation in a unit volume):

    x_world = s_f · x_template + t_f

A :class:`ScalpModel` is that head in world coordinates: a closed triangle mesh, a mask of its scalp
faces (where strands root), per-vertex UVs in [-1, 1]² on the scalp (a polar map around the crown,
the layout strand models use), and the head solid's signed distance (negative inside) for the
voxel boolean of :mod:`panohair.volume.hair_volume`.

Default template (no download, no licence): the synthetic teacher family's *median head* — every
style parameter at its median but the ear, which is the family's largest (:func:`template_ear_size`
says why), hair removed — expressed in a template frame centred on the cranium
centre with unit = the median cranium half-height, so the template is a generic unit head.
Its universal fit was derived by :func:`derive_universal_fit` (least squares of the template's SDF
over points on the true heads of seeds 0–199, scalp included) and is recorded in
:data:`UNIVERSAL_FIT`; ``tests/volume/test_scalp.py`` re-derives it on a subset.

A FLAME model file (:func:`flame_scalp`, via :mod:`panohair.volume.flame`) is placed the same way:
its neutral template is fitted once, by scale and translation, onto the procedural template in the
world frame (the same derivation, with the procedural head as the reference surface). Its scalp is
the FLAME masks file's ``scalp`` region when given, else the faces above the procedural hairline.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
import torch
from torch import Tensor

from panohair.errors import InputError
from panohair.extract.mesh import marching_cubes

__all__ = [
    "TEMPLATE_CENTRE",
    "TEMPLATE_UNIT",
    "UNIVERSAL_FIT",
    "ScalpModel",
    "derive_universal_fit",
    "fit_similarity",
    "polar_uv",
    "procedural_scalp",
    "true_head_points",
]

TEMPLATE_CENTRE = (0.0, 0.05, -0.02)
"""World position of the template origin (the synthetic family's cranium centre)."""
TEMPLATE_UNIT = 0.21
"""World length of one template unit (the median cranium half-height)."""

UNIVERSAL_FIT = (0.2095, (0.0, 0.0491, -0.0197))
"""(s_f, t_f) of the procedural template, from ``derive_universal_fit(range(200), per_head=1000)``:
s_f = 0.20953, t_f = (0.0000, 0.0491, −0.0197), rounded to 0.1 mm (with the median ear, before
stop 51: 0.20959, (0.0000, 0.0490, −0.0197)). The fit's residual RMS over
the 200 true heads is 6.4 mm: the spread of head sizes in the family, which one similarity cannot
follow (the paper: "less accurate for facial regions, sufficient for scalp localisation")."""

SDFNp = Callable[[np.ndarray], np.ndarray]


@dataclass
class ScalpModel:
    """A head with a scalp region, in world coordinates.

    vertices: (V, 3) float32; faces: (F, 3) int64, closed and outward-wound; scalp_faces: (F,) bool;
    uv: (V, 2) float32 in [-1, 1]² (meaningful on scalp vertices; NaN elsewhere); head_sdf: maps
    world points (M, 3) float32 to signed distances (M,) (negative inside the head solid);
    name: where it came from ("procedural" or the FLAME file); fit: {"scale": s, "translation":
    [x, y, z]} — the universal fit that placed it; centre: (3,) world position of the cranium
    centre (the template origin under the universal fit), which :meth:`scaled` and
    :meth:`stretched` keep fixed; stretch: the per-axis factors :meth:`stretched` applied after
    the fit (:mod:`panohair.volume.head_fit`); shrink: the factor :meth:`scaled` applied after
    that (1, 1, 1 and 1: the universal fit alone).
    """

    vertices: np.ndarray
    faces: np.ndarray
    scalp_faces: np.ndarray
    uv: np.ndarray
    head_sdf: SDFNp
    name: str
    fit: dict = field(default_factory=dict)
    centre: tuple[float, float, float] = UNIVERSAL_FIT[1]
    stretch: tuple[float, float, float] = (1.0, 1.0, 1.0)
    shrink: float = 1.0

    def scaled(self, k: float) -> ScalpModel:
        """The same head scaled by k ∈ (0, 1] about :attr:`centre` (vertices and SDF alike:
        head_sdf'(x) = k · head_sdf(c + (x − c) / k)); UVs and masks unchanged."""
        if not (np.isfinite(k) and 0 < k <= 1):
            raise InputError(f"a head model's shrink factor must lie in (0, 1], got {k!r}")
        if k == 1:
            return self
        return replace(self._axis_scaled(np.full(3, k, np.float32)), shrink=self.shrink * k)

    def stretched(self, axes) -> ScalpModel:
        """The same head scaled by axes (3,) > 0 along x, y, z about :attr:`centre`: vertices
        c + a ⊙ (v − c), and head_sdf'(x) = min(a) · head_sdf(c + (x − c) ⊘ a), which has the
        right sign and underestimates the distance by at most max(a) / min(a); UVs and masks
        unchanged."""
        a = np.asarray(axes, np.float64).reshape(-1)
        if a.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(a > 0)):
            raise InputError(f"a head model's stretch needs three positive factors, got {axes!r}")
        if np.all(a == 1):
            return self
        return replace(self._axis_scaled(a.astype(np.float32)),
                       stretch=tuple(float(s * f) for s, f in zip(self.stretch, a)))

    def _axis_scaled(self, a: np.ndarray) -> ScalpModel:
        c = np.asarray(self.centre, np.float32)
        inner, k = self.head_sdf, np.float32(a.min())

        def sdf(points: np.ndarray) -> np.ndarray:
            return (k * inner((c + (np.asarray(points, np.float32) - c) / a).astype(np.float32))).astype(np.float32)

        return replace(self, vertices=(c + a * (self.vertices - c)).astype(np.float32), head_sdf=sdf)

    @property
    def scalp_vertex_mask(self) -> np.ndarray:
        """(V,) bool: vertices of at least one scalp face."""
        mask = np.zeros(len(self.vertices), bool)
        mask[self.faces[self.scalp_faces].reshape(-1)] = True
        return mask


# ------------------------------------------------------------------------------------------------
# The procedural template (the synthetic family's median head, with its largest ear)
# ------------------------------------------------------------------------------------------------


def template_ear_size() -> float:
    """The template's ear scale: the family's largest (the upper bound of ``ear_size``), not its
    median. Under the hair the ear cannot be seen, so the head model's ear there is a guess, and
    the two ways it can be wrong are not alike: an ear smaller than the true one lets strands
    through the true ear (with the median ear: 0.3 % of the standard set's strands, on 22 of its
    100 seeds, nearly all behind the ears, and 21 of the 22 seeds with ears larger than the
    median, which 48 of the 100 have), one larger costs only a few millimetres of hair volume
    around an ear that is smaller. Measured at stop 51: README, Known limits, "Strands crossing
    the head"."""
    from panohair.teachers.synthetic.params import PARAM_SPECS

    return float(next(hi for name, _, hi, _ in PARAM_SPECS if name == "ear_size"))


@lru_cache(maxsize=1)
def _template_heads():
    """The synthetic family's median head with the family's largest ear (:func:`template_ear_size`)."""
    from panohair.teachers.synthetic.fields import SyntheticHeads
    from panohair.teachers.synthetic.params import LATENT_DIM, params_from_latent

    # Φ(0) = 1/2: z = 0 puts every style parameter at its median.
    median = params_from_latent(torch.zeros(1, LATENT_DIM))
    return SyntheticHeads(replace(median, ear_size=torch.full_like(median.ear_size, template_ear_size())))


def template_sdf(q: Tensor) -> Tensor:
    """SDF of the template head in template units at template points q (M, 3) → (M,)."""
    c = torch.tensor(TEMPLATE_CENTRE, dtype=q.dtype, device=q.device)
    return _template_heads().head_sdf((q * TEMPLATE_UNIT + c)[None])[0] / TEMPLATE_UNIT


def _world_sdf(scale: float, translation) -> Callable[[Tensor], Tensor]:
    t = torch.as_tensor(translation, dtype=torch.float32)

    def sdf(x: Tensor) -> Tensor:
        return scale * template_sdf((x - t.to(x)) / scale)

    return sdf


def _numpy_sdf(fn: Callable[[Tensor], Tensor], chunk: int = 1 << 18) -> SDFNp:
    def sdf(points: np.ndarray) -> np.ndarray:
        pts = torch.as_tensor(np.asarray(points, np.float32).reshape(-1, 3))
        with torch.no_grad():
            return torch.cat([fn(p) for p in pts.split(chunk)]).numpy() if len(pts) else np.zeros(0, np.float32)

    return sdf


def polar_uv(vertices: np.ndarray, mask: np.ndarray, centre, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Polar UVs of the scalp: radius = angle from the crown axis / its maximum, angle = azimuth.

    vertices: (V, 3); mask: (V,) bool (scalp vertices); centre: (3,) the axis origin. Returns
    (V, 2) float32 in [-1, 1]², u = ρ sin φ, v = ρ cos φ with φ = 0 toward the face (+z); NaN
    outside the mask. Injective on any cap around the crown (what a scalp is).
    """
    d = vertices.astype(np.float64) - np.asarray(centre, np.float64)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    polar = np.arccos(np.clip((d @ up) / np.maximum(np.linalg.norm(d, axis=1), 1e-12), -1, 1))
    phi = np.arctan2(d[:, 0], d[:, 2])
    uv = np.full((len(vertices), 2), np.nan, np.float32)
    if mask.any():
        rho = polar / max(float(polar[mask].max()), 1e-9)
        uv[mask] = np.stack([rho * np.sin(phi), rho * np.cos(phi)], 1)[mask]
    return uv


@lru_cache(maxsize=4)
def _template_mesh(resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Template-unit mesh of the template head (neck capped) and its scalp-face mask."""
    bound = 2.0  # template units: the head spans about ±1.1, the neck is cut at y = −2
    ax = torch.linspace(-bound, bound, resolution)
    xx, yy, zz = torch.meshgrid(ax, ax, ax, indexing="ij")
    q = torch.stack([xx, yy, zz], -1).reshape(-1, 3)
    with torch.no_grad():
        sdf = torch.cat([template_sdf(p) for p in q.split(1 << 18)]).reshape((resolution,) * 3).numpy()
    verts, faces = marching_cubes(sdf, bound)
    c = torch.tensor(TEMPLATE_CENTRE)
    world = torch.from_numpy(verts) * TEMPLATE_UNIT + c
    centroids = world[torch.from_numpy(faces)].mean(1)[None]
    with torch.no_grad():
        scalp = _template_heads().scalp_mask(centroids)[0].numpy() > 0.5
    return verts, faces, scalp


def procedural_scalp(fit: tuple[float, tuple[float, float, float]] = UNIVERSAL_FIT,
                     mesh_resolution: int = 96) -> ScalpModel:
    """The default scalp model: the procedural template placed by ``fit`` = (s_f, t_f)."""
    scale, translation = fit
    verts, faces, scalp = _template_mesh(mesh_resolution)
    world = (verts * scale + np.asarray(translation, np.float32)).astype(np.float32)
    uv = polar_uv(world, _vertex_mask(faces, scalp, len(world)), translation)
    return ScalpModel(world, faces, scalp, uv, _numpy_sdf(_world_sdf(scale, translation)), "procedural",
                      {"scale": float(scale), "translation": [float(v) for v in translation]},
                      centre=tuple(float(v) for v in translation))


def _vertex_mask(faces: np.ndarray, face_mask: np.ndarray, n: int) -> np.ndarray:
    mask = np.zeros(n, bool)
    mask[faces[face_mask].reshape(-1)] = True
    return mask


# ------------------------------------------------------------------------------------------------
# Fitting
# ------------------------------------------------------------------------------------------------


def _lbfgs_similarity(residual: Callable[[Tensor, Tensor], Tensor], init_scale: float, init_translation,
                      steps: int = 60) -> tuple[float, tuple[float, float, float], float]:
    """Minimise mean residual(s, t)² over a scale s > 0 and translation t (3,) by L-BFGS.
    Returns (s, t, rms residual)."""
    log_s = torch.tensor(float(np.log(init_scale)), dtype=torch.float64, requires_grad=True)
    t = torch.tensor(np.asarray(init_translation, np.float64), requires_grad=True)
    opt = torch.optim.LBFGS([log_s, t], lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")

    def closure() -> Tensor:
        opt.zero_grad()
        loss = residual(log_s.exp(), t).pow(2).mean()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        rms = float(residual(log_s.exp(), t).pow(2).mean().sqrt())
    return float(log_s.detach().exp()), tuple(float(v) for v in t.detach()), rms


def fit_similarity(points: Tensor, reference_sdf: Callable[[Tensor], Tensor], init_scale: float,
                   init_translation, steps: int = 60) -> tuple[float, tuple[float, float, float], float]:
    """Scale s and translation t placing a template onto world points p (M, 3).

    Minimises mean (s · T((p − t)/s))², the squared distance of p to the template placed by (s, t)
    (T = ``reference_sdf`` in template units, template points (M, 3) → (M,)). Returns (s, t, rms
    residual in p's units).
    """
    p = points.detach().to(torch.float64)
    return _lbfgs_similarity(lambda s, t: s * template_like(reference_sdf, (p - t) / s), init_scale,
                             init_translation, steps)


def template_like(fn: Callable[[Tensor], Tensor], q: Tensor) -> Tensor:
    """fn at float64 points through float32 (the template SDFs are float32 functions)."""
    return fn(q.float()).double()


def true_head_points(seeds, per_head: int = 2000, min_y: float = -0.15, seed: int = 0) -> Tensor:
    """Points on the synthetic teacher's true heads (hair removed), scalp included: (N·per_head, 3).

    Random points in the head's box, Newton-projected onto the head SDF's zero set; points below
    ``min_y`` (the neck leaving the box) are dropped.
    """
    from panohair.teachers.synthetic.fields import SyntheticHeads

    heads = SyntheticHeads.from_seed(list(seeds))
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(len(heads), per_head, 3, generator=g) - 0.5) * torch.tensor([0.45, 0.55, 0.5])
    x = x + torch.tensor([0.0, 0.03, 0.0])
    for _ in range(12):
        x = x.detach().requires_grad_(True)
        s = heads.head_sdf(x)
        (gr,) = torch.autograd.grad(s.sum(), x)
        x = x - (s / gr.pow(2).sum(-1).clamp_min(1e-6))[..., None] * gr
    with torch.no_grad():
        ok = (heads.head_sdf(x).abs() < 1e-4) & (x[..., 1] > min_y)
    return x.detach()[ok]


def derive_universal_fit(seeds=range(200), per_head: int = 2000) -> tuple[float, tuple[float, float, float], float]:
    """The procedural template's universal fit (s_f, t_f, rms) over the true heads of ``seeds``."""
    pts = true_head_points(seeds, per_head)
    return fit_similarity(pts, template_sdf, TEMPLATE_UNIT, TEMPLATE_CENTRE)


# ------------------------------------------------------------------------------------------------
# FLAME (a user-supplied model file)
# ------------------------------------------------------------------------------------------------


def derive_flame_fit(vertices: np.ndarray, fit=UNIVERSAL_FIT) -> tuple[float, tuple[float, float, float], float]:
    """The universal fit of a neutral FLAME template (V, 3) in its own units: the scale and
    translation that put its surface onto the procedural template placed by ``fit`` (minimising
    the procedural SDF at s·v + t over the vertices above the neck). Returns (s, t, rms)."""
    v = np.asarray(vertices, np.float64)
    world = _world_sdf(*fit)
    ref = procedural_scalp(fit).vertices.astype(np.float64)
    # Initial guess: the same width (x: ears to ears, no neck involved), tops and x/z centres aligned.
    s0 = float(np.ptp(ref[:, 0]) / max(np.ptp(v[:, 0]), 1e-12))
    t0 = (ref.max(0) + ref.min(0)) / 2 - s0 * (v.max(0) + v.min(0)) / 2
    t0[1] = ref[:, 1].max() - s0 * v[:, 1].max()
    top, bottom = v[:, 1].max(), v[:, 1].min()
    keep = v[:, 1] > bottom + 0.25 * (top - bottom)  # above the neck: both heads agree there
    p = torch.from_numpy(v[keep])
    return _lbfgs_similarity(lambda s, t: template_like(world, s * p + t), s0, t0)


def flame_scalp(path, masks_path=None, fit: tuple[float, tuple[float, float, float]] | None = None,
                spacing: float = 0.004) -> ScalpModel:
    """A scalp model from a user's FLAME file (``generic_model.pkl``; restricted loader, no chumpy).

    The neutral template is placed by ``fit`` (default: :func:`derive_flame_fit`, a universal fit,
    the same for every head). The scalp is the masks file's ``scalp`` region when ``masks_path``
    (FLAME_masks.pkl) is given, else the faces above the procedural template's hairline. The head
    solid's SDF is voxelised at ``spacing`` (the neck and eye openings are capped first). Its
    cranium centre is the procedural template's under :data:`UNIVERSAL_FIT`, onto which it is fitted.
    """
    from panohair.volume.flame import load_flame, load_flame_masks
    from panohair.volume.voxelize import close_boundary_loops, mesh_signed_distance

    model = load_flame(path)
    if fit is None:
        scale, translation, _ = derive_flame_fit(model.vertices)
    else:
        scale, translation = check_fit(fit)
    world = (model.vertices.astype(np.float64) * scale + np.asarray(translation)).astype(np.float32)
    closed_v, closed_f, _ = close_boundary_loops(world, model.faces)
    n_orig = len(model.faces)
    if masks_path is not None:
        masks = load_flame_masks(masks_path, n_vertices=len(model.vertices))
        if "scalp" not in masks:
            raise InputError(f"{masks_path} has no 'scalp' region (regions: {', '.join(sorted(masks))})")
        in_scalp = np.zeros(len(closed_v), bool)
        in_scalp[masks["scalp"]] = True
        scalp_faces = in_scalp[closed_f].all(1)
    else:
        centroids = torch.from_numpy(closed_v[closed_f].mean(1))[None]
        with torch.no_grad():
            cut = _template_heads().hairline_cut(centroids)[0].numpy()
        scalp_faces = cut < -0.002
    scalp_faces[n_orig:] = False  # the caps are not skin
    uv = polar_uv(closed_v, _vertex_mask(closed_f, scalp_faces, len(closed_v)), TEMPLATE_CENTRE)
    sdf = mesh_signed_distance(world, model.faces, spacing)
    return ScalpModel(closed_v, closed_f, scalp_faces, uv, sdf, f"flame:{path}",
                      {"scale": float(scale), "translation": [float(v) for v in translation]})


def check_fit(fit) -> tuple[float, tuple[float, float, float]]:
    """Validate a (scale, translation) pair from a user or a file; InputError if malformed."""
    try:
        scale, translation = fit
        scale = float(scale)
        translation = tuple(float(v) for v in translation)
    except (TypeError, ValueError):
        raise InputError(f"a fit is (scale, (tx, ty, tz)), got {fit!r}") from None
    if not (np.isfinite(scale) and scale > 0) or len(translation) != 3 or not np.all(np.isfinite(translation)):
        raise InputError(f"a fit needs a positive scale and a finite 3-vector translation, got {fit!r}")
    return scale, translation
