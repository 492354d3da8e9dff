"""Keeping the universal fit's head under the hair: shrink it where the hair's surface says it is too big.

The universal fit (:mod:`panohair.volume.scalp`) places one head model for every head. Where a
true head is smaller than the model, the model's scalp lies *above* the hair's outer surface or
just below it, and the voxel boolean of :mod:`panohair.volume.hair_volume` leaves little or no hair
(synthetic teacher, 256³: on seed 1050, a thin hair, all of the true hair lay inside the model and
the volume's IoU with the truth was 0.00). The student's surface is evidence against such a fit:
a head lies inside its hair, and hair has some thickness. So the model is shrunk about its cranium
centre by the largest factor k ≤ 1 for which the scalp lies at least ``min_thickness`` under the
outer surface at all but ``share`` of the scalp vertices under the hair (the share absorbs label
noise). The scalp within ``hairline`` of the skin is left out of the count: at the hairline the
hair thins to nothing over a scalp that is where it should be. A head model that already lies deep
enough is left as it is; nothing is ever enlarged, since thick hair over a small head is as
likely as thin hair over a big one.

Depth under the surface: the distance to the nearest vertex of the head mesh (its vertices lie
at most one voxel apart), positive where the student's SDF grid is negative. "Under the hair":
that nearest vertex is hair, and no skin vertex (the mesh's others) lies within ``hairline``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from panohair.extract.head import HeadMesh
from panohair.volume.scalp import ScalpModel

__all__ = ["HAIRLINE_BAND", "MIN_HAIR_THICKNESS", "SHALLOW_SHARE", "depth_under_surface", "fit_under_hair"]

MIN_HAIR_THICKNESS = 0.004
"""How far under the hair's outer surface the scalp must lie (world units ≈ metres: 4 mm, the
synthetic family's thinnest hair). It was 8 mm with the universal fit alone; after the fit to the
hair's shell, 8 mm shrank models under thin hair (5–7 mm), already too small, on 8 of the 100 standard seeds and
3 of 40 held-out ones, and 4 mm raised the IoU on 7 and 3 of them (docs/known_limits.md)."""
SHALLOW_SHARE = 0.10
"""The share of the scalp vertices under the hair allowed to lie shallower (first 5 %, which on
held-out seeds shrank right models as often as wrong ones: docs/known_limits.md)."""
HAIRLINE_BAND = 0.02
"""Scalp vertices this close to a skin vertex (2 cm) are the hairline's and do not count."""


def depth_under_surface(head: HeadMesh, points: np.ndarray, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(depth (M,), nearest (M,)): the distance of points (M, 3) to the nearest head-mesh vertex,
    signed positive inside the head-and-hair surface, and that vertex's index."""
    tree = cKDTree(head.vertices) if tree is None else tree
    dist, nearest = tree.query(np.asarray(points, np.float64))
    spec = head.spec
    s = head.sdf.sample((np.asarray(points, np.float64) + spec.bound) / spec.spacing)
    return np.where(s < 0, dist, -dist).astype(np.float32), nearest


def fit_under_hair(scalp: ScalpModel, head: HeadMesh, min_thickness: float = MIN_HAIR_THICKNESS,
                   share: float = SHALLOW_SHARE, hairline: float = HAIRLINE_BAND, threshold: float = 0.5,
                   min_scale: float = 0.75, steps: int = 14) -> ScalpModel:
    """The head model, shrunk by :meth:`ScalpModel.scaled` just enough that no more than ``share``
    of its scalp vertices under the hair lie less than ``min_thickness`` under the outer surface
    (module docstring); ``scalp`` itself when it already does, when nothing of it is under the
    hair, or when the head mesh is empty. The factor is found by bisection to 2^-steps of
    [min_scale, 1]; a model that needs more than ``min_scale`` gets min_scale."""
    if len(head.vertices) == 0 or len(scalp.vertices) == 0:
        return scalp
    is_hair = head.hair >= threshold
    if not is_hair.any():
        return scalp
    tree = cKDTree(head.vertices)
    skin = cKDTree(head.vertices[~is_hair]) if not is_hair.all() else None
    centre = np.asarray(scalp.centre, np.float64)
    verts = scalp.vertices[scalp.scalp_vertex_mask].astype(np.float64)

    def shallow(k: float) -> float:
        """The share of the scalp under the hair shallower than min_thickness, the model scaled by k
        (which scalp is under the hair is read at the scaled model: it moves with k)."""
        p = centre + k * (verts - centre)
        depth, nearest = depth_under_surface(head, p, tree)
        under = is_hair[nearest]
        if skin is not None:
            under &= skin.query(p, distance_upper_bound=hairline)[0] >= hairline
        return float((depth[under] < min_thickness).mean()) if under.any() else 0.0

    if shallow(1.0) <= share:
        return scalp
    lo, hi = min_scale, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if shallow(mid) <= share else (lo, mid)
    return scalp.scaled(lo)
