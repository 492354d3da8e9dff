"""Fitting the head model to one head: its three axes, read from the visible skin and the hair's shell.

The universal fit (:mod:`panohair.volume.scalp`) places one head model for every head; in the
synthetic family the skull's three semi-axes vary by ±15 mm independently, and that spread is the
fit's 6.4 mm RMS. Two things the student's surface shows say more about the skull under one
head's hair:

* the *skin* above the jaw (forehead, temples, ears, face, nape): where the skull shows (the
  forehead, the temples, above the ears) the head model should pass through it, and elsewhere
  the model's face follows the skull's axes at least loosely;
* the *hair's outer surface* over the crown: hair lies on the scalp in a layer of some thickness
  T, so that surface lies about T outside the skull, all around.

Either alone is not enough: the skin lies mostly on one side of the skull (fitting a scale and
translation to it extrapolates: docs/known_limits.md), and the outer surface cannot tell thick
hair over a small head from thin hair over a big one. Together they are: the skin fixes the skull
where it shows, the shell its shape elsewhere up to the one number T, which the skin then fixes
too. So the model is stretched about its cranium centre by factors a = (a_x, a_y, a_z) and T is
fitted alongside, minimising a Huber loss of

    d(p)        over skin vertices p above ``min_y`` (the jaw and neck vary on their own), and
    d(p) − T    over hair vertices farther than :data:`SHELL_GAP` from any skin vertex and above
                the centre (the crown's shell, not a hairline's fillet or a curtain hanging free),

d the distance to the stretched model (its SDF at c + (p − c) ⊘ a over the norm of its gradient
there divided by a). The assumption is hair of roughly even thickness over the crown (the
synthetic family's is exactly even); the Huber scale absorbs the student's 2 mm surface error,
the face's own variation and stray labels. A head with too few of either kind of point keeps the
universal fit. :mod:`panohair.volume.under_hair` still shrinks the result where the hair's
surface shows it too big. Measured (docs/known_limits.md): the hair volume's IoU with the truth on the standard
and on held-out seeds, and the choices above (all the skin rather than a band below the hairline,
``min_y``) tried on seeds 1000–1009 and checked on held-out ones.

By default (``--head-fit teacher``; ``shell`` is the fit above on the student's own surface) the
fit reads the *teacher's* surface:
each skin and shell point (chosen, and labelled, on the student's mesh as above) is moved along
the student's normal to the nearest crossing of the teacher's surface density within
:data:`SNAP_REACH` (:func:`snap_to_surface`; a point with none is dropped). The student regresses
every head toward the family's average hair (its face lies inside the true one under thin hair
and outside under thick, its hair's shell the other way: docs/known_limits.md), and that error,
not the fit, is what put thin hair's scalp inside the skull. The teacher is at hand whenever a
latent is (its tri-grid is the student's input), and its density at a few thousand points ×
:data:`SNAP_STEPS` costs a fraction of a second. On the synthetic teacher the density is the
exact one, so the fit then reads the true surface; on PanoHead it reads the σ = 10 level of
PanoHead's own shape export, noisier in hair, which the Huber loss and the dropped points absorb.
Measured (docs/known_limits.md, stop 45; seeds 1000–1019): the placed scalp's median offset from the true skull
−0.8–0.0 mm on every seed against −2.2–+3.0 mm on the student's surface; the hair volume's IoU
0.835 → 0.858 on the standard set, 0.842 → 0.865 on held-out seeds; strands entering the head
2.1 % → 0.2 %.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from panohair.errors import require
from panohair.extract.head import HeadMesh
from panohair.volume.scalp import ScalpModel
from panohair.volume.under_hair import fit_under_hair

__all__ = ["HEAD_FITS", "SHELL_GAP", "SNAP_REACH", "ShellFit", "SurfaceFn", "fit_to_hair_shell", "place_head_model",
           "shell_mask", "snap_to_surface"]

HEAD_FITS = ("shell", "teacher", "universal")
"""How a head model is placed per head: fitted to the hair's shell on the student's surface (this
module), the same fit on the teacher's surface (module docstring), or the universal fit alone (the
paper's); all are then shrunk under the hair where needed."""
SurfaceFn = Callable[[np.ndarray], np.ndarray]
"""A surface given as points (M, 3) → (M,), positive inside and ≤ 0 outside (the teacher's
density minus its surface density)."""
SNAP_REACH = 0.008
"""How far along its normal (each way, world units: 8 mm) a point looks for the teacher's surface."""
SNAP_STEPS = 33
"""Samples along that reach (0.5 mm apart); the crossing is interpolated linearly between two."""
SHELL_GAP = 0.02
"""Hair vertices this far from any skin (2 cm) are the shell's."""
HUBER_SCALE = 0.003
"""Residuals past 3 mm count linearly (the student's surface is 1.7–1.9 mm off the truth on average)."""
AXIS_BOUNDS = (0.8, 1.25)
"""The stretch allowed per axis (the family's semi-axes span about ±8 %)."""
MAX_THICKNESS = 0.08
"""The thickest hair the fit may explain (world units; the extrusion depth)."""
MIN_POINTS = 50
"""Fewer skin or shell points than this: the fit is not attempted."""


@dataclass
class ShellFit:
    """axes (3,): the stretch; thickness: T (world units)."""

    axes: np.ndarray
    thickness: float


def _pick(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return points[rng.choice(len(points), n, replace=False)] if len(points) > n else points


def shell_mask(candidates: np.ndarray, skin: np.ndarray, centre: np.ndarray, gap: float = SHELL_GAP) -> np.ndarray:
    """(M,) bool: which hair points (M, 3) the fit reads as the crown's shell — above the cranium
    centre and farther than ``gap`` from every skin point (S, 3)."""
    above = candidates[:, 1] > centre[1]
    if len(skin) == 0 or not above.any():
        return above
    far = np.zeros(len(candidates), bool)
    far[above] = cKDTree(skin).query(candidates[above], distance_upper_bound=gap)[0] >= gap
    return far


def snap_to_surface(points: np.ndarray, normals: np.ndarray, inside: SurfaceFn, reach: float = SNAP_REACH,
                    steps: int = SNAP_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) moved along their outward unit normals (M, 3) to the nearest inside-to-outside
    crossing of ``inside`` within ±``reach``; returns (the moved points (M, 3), found (M,) bool:
    False where no crossing lies in reach, those points unmoved). One call of ``inside`` on
    M × ``steps`` points."""
    t = np.linspace(-reach, reach, steps)
    q = points[:, None, :] + t[None, :, None] * normals[:, None, :]
    f = np.asarray(inside(q.reshape(-1, 3)), np.float64).reshape(len(points), steps)
    cross = (f[:, :-1] > 0) & (f[:, 1:] <= 0)
    score = np.where(cross, np.abs(0.5 * (t[:-1] + t[1:]))[None], np.inf)
    k = score.argmin(1)
    found = cross.any(1)
    rows = np.arange(len(points))
    f0, f1 = f[rows, k], f[rows, k + 1]
    w = np.where(found, f0 / np.where(found, f0 - f1, 1.0), 0.0)
    shift = np.where(found, t[k] + w * (t[1] - t[0]), 0.0)
    return points + shift[:, None] * normals, found


def _sdf_normals(head: HeadMesh, points: np.ndarray) -> np.ndarray:
    """(M, 3) outward unit normals of the head's SDF grid at points (M, 3) (central differences,
    one voxel)."""
    spec = head.spec
    idx = (np.asarray(points, np.float64) + spec.bound) / spec.spacing
    grad = np.stack([head.sdf.sample(idx + e) - head.sdf.sample(idx - e) for e in np.eye(3)], 1)
    return grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)


def _on_surface(points: np.ndarray, head: HeadMesh, surface: SurfaceFn | None) -> np.ndarray:
    """The points snapped to ``surface`` (those it finds; :func:`snap_to_surface`), or as they are
    when ``surface`` is None."""
    if surface is None or len(points) == 0:
        return points
    moved, found = snap_to_surface(points, _sdf_normals(head, points), surface)
    return moved[found]


def fit_to_hair_shell(scalp: ScalpModel, head: HeadMesh, gap: float = SHELL_GAP, min_y: float = -0.05,
                      threshold: float = 0.5, per_kind: int = 3000, seed: int = 0,
                      surface: SurfaceFn | None = None) -> tuple[ScalpModel, ShellFit | None]:
    """The head model stretched about its centre to the head (module docstring), and the fit;
    (``scalp``, None) when the head has fewer than :data:`MIN_POINTS` skin or shell points.

    head: the student's head mesh (vertices (V, 3), hair (V,)); at most ``per_kind`` points of
    each kind are drawn (with ``seed``), which keeps the fit under a second. surface: where given
    (the teacher's), the drawn points are snapped to it first and the fit reads those."""
    v = np.asarray(head.vertices, np.float64)
    is_hair = np.asarray(head.hair) >= threshold
    if is_hair.sum() < MIN_POINTS or (~is_hair).sum() < MIN_POINTS:
        return scalp, None
    hair, skin = v[is_hair], v[~is_hair]
    centre = np.asarray(scalp.centre, np.float64)
    rng = np.random.default_rng(seed)
    skin_pts = _pick(skin[skin[:, 1] > min_y], per_kind, rng)
    # the shell's candidates, drawn before the distance query (the query over every hair vertex
    # of a 512³ mesh took most of the fit's time)
    crown = _pick(hair[hair[:, 1] > centre[1]], 4 * per_kind, rng)
    shell_pts = _pick(crown[shell_mask(crown, skin, centre, gap)], per_kind, rng)
    skin_pts, shell_pts = _on_surface(skin_pts, head, surface), _on_surface(shell_pts, head, surface)
    if len(skin_pts) < MIN_POINTS or len(shell_pts) < MIN_POINTS:
        return scalp, None
    pts = np.concatenate([skin_pts, shell_pts])
    is_shell = np.r_[np.zeros(len(skin_pts)), np.ones(len(shell_pts))]
    h = 1e-3  # finite differences of the model's SDF (world units at the unstretched model)
    offsets = np.concatenate([np.zeros((1, 3)), h * np.eye(3), -h * np.eye(3)])
    memo: dict = {}

    def evaluate(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The residuals (M,) and their Jacobian (M, 4) at theta = (a, T), from one stencil of
        model SDF values: ∂d/∂a_i = ∂_i f · (−(p − c)_i / a_i²) / |∇_p f| (the normalisation taken
        as constant: the residuals are exact, their Jacobian first order)."""
        key = theta.tobytes()
        if key not in memo:
            a, thickness = theta[:3], theta[3]
            q = centre + (pts - centre) / a
            f = scalp.head_sdf((q[None] + offsets[:, None]).reshape(-1, 3).astype(np.float32))
            f = f.astype(np.float64).reshape(len(offsets), -1)
            grad_q = (f[1:4] - f[4:7]).T / (2 * h)
            norm = np.maximum(np.linalg.norm(grad_q / a, axis=1), 1e-6)  # |∇_p f|
            jac = np.empty((len(pts), 4))
            jac[:, :3] = grad_q * (-(pts - centre) / a ** 2) / norm[:, None]
            jac[:, 3] = -is_shell
            memo.clear()
            memo[key] = (f[0] / norm - thickness * is_shell, jac)
        return memo[key]

    lo, hi = AXIS_BOUNDS
    sol = least_squares(lambda t: evaluate(t)[0], np.r_[np.ones(3), 0.02], jac=lambda t: evaluate(t)[1],
                        bounds=([lo] * 3 + [0.0], [hi] * 3 + [MAX_THICKNESS]), loss="huber",
                        f_scale=HUBER_SCALE, x_scale=np.r_[np.full(3, 0.05), 0.01])
    fit = ShellFit(sol.x[:3].copy(), float(sol.x[3]))
    return scalp.stretched(fit.axes), fit


def place_head_model(scalp: ScalpModel, head: HeadMesh, fit: str = "shell", under_hair: dict | None = None,
                     surface: SurfaceFn | None = None) -> ScalpModel:
    """The head model for one head: the universal fit, stretched to the hair's shell when ``fit``
    is "shell" (on the student's surface) or "teacher" (on ``surface``, the teacher's, which it
    then needs), then shrunk under the hair where needed (:func:`fit_under_hair`, with
    ``under_hair`` as its keyword arguments)."""
    require(fit in HEAD_FITS, f"unknown head fit {fit!r}: choose one of {', '.join(HEAD_FITS)}")
    require(fit != "teacher" or surface is not None, "--head-fit teacher needs the teacher's surface (its latent)")
    if fit in ("shell", "teacher"):
        scalp, _ = fit_to_hair_shell(scalp, head, surface=surface if fit == "teacher" else None)
    return fit_under_hair(scalp, head, **(under_hair or {}))
