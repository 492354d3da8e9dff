"""The hair's outer surface: the part of the head mesh classified as hair, with 3D orientations.

The paper evaluates the semantic masks and orientations at the head mesh's vertices and keeps the
points classified as hair. :func:`hair_surface` does this on faces and cleans the label map first,
so that what comes out is one (or a few) clean patches of surface rather than a speckled set:

1. **Faces, not vertices.** A face is hair when the mean hair probability of its three vertices
   is ≥ ``threshold``. Selecting vertices would leave one-vertex dangling triangles and a ragged
   boundary; a face label gives a boundary made of whole edges.
2. **Boundary smoothing.** ``boundary_smoothing`` passes of a majority filter over edge-adjacent
   faces: a face takes the label held by ≥ 2 of its (up to) 3 neighbours. Marching-cubes
   triangles are small and irregular, so a thresholded label boundary has single-triangle teeth
   (hair faces with one hair neighbour) and notches (the reverse); these flip. Each pass updates
   in two half-steps, hair faces first, then non-hair faces: flipping every face at once makes a
   tooth and the notch beside it swap labels forever (a period-2 oscillation that leaves as many
   teeth as it started with), whereas filling notches after removing teeth creates no new tooth.
3. **Hole filling.** A connected region of non-hair faces (edge-connected) that is entirely
   surrounded by hair (none of its faces has an edge held by no other face, and it touches hair)
   and whose area is < ``min_hole_share`` × the hair area becomes hair. A speckle of non-hair
   label inside the hair is a classification error, not a bald spot; a larger one (a real bald
   patch) and the face/neck region, which is huge, stay.
4. **Island removal.** Hair components (edge-connected) with area < ``min_island_share`` × the
   total hair area are dropped: stray hair labels on the face, ears or neck. The largest
   component is always kept, so cleaning never turns a hairy head bald.
5. **Extraction.** The kept faces become a submesh with unused vertices dropped; orientation
   (renormalised to unit length) and hair probability are carried to its vertices through
   ``vertex_index``, the head-mesh id of each kept vertex.

Orientations are line directions: v and −v mean the same, and the sign given is passed through.
A head with no hair face left gives an empty :class:`HairSurface` (a bald head is valid input);
malformed input raises :class:`panohair.errors.InputError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from panohair.errors import InputError
from panohair.extract.mesh import (
    check_faces,
    connected_components,
    face_adjacency,
    face_areas,
    submesh,
)

__all__ = ["HairSurface", "hair_surface"]


@dataclass
class HairSurface:
    """The hair part of a head mesh.

    vertices (V', 3) float32 world coordinates; faces (F', 3) int64 into them, head-mesh winding;
    orientation (V', 3) float32 unit direction per vertex (sign carries no meaning); hair (V',)
    float32 hair probability; vertex_index (V',) int64 head-mesh id of each vertex, so that
    ``vertices == head_vertices[vertex_index]``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    orientation: np.ndarray
    hair: np.ndarray
    vertex_index: np.ndarray

    @classmethod
    def empty(cls) -> HairSurface:
        """No hair: 0 vertices, 0 faces."""
        return cls(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.float32),
                   np.zeros(0, np.float32), np.zeros(0, np.int64))

    @property
    def is_empty(self) -> bool:
        return len(self.faces) == 0


def _unit_interval(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise InputError(f"{name} must be in [0, 1], got {value!r}")
    return v


def _check_inputs(vertices, faces, hair_prob, orientation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"vertices must be (V, 3), got shape {v.shape}")
    if not np.isfinite(v).all():
        raise InputError("vertices hold non-finite values")
    n = len(v)
    f, _ = check_faces(faces, n)
    p = np.asarray(hair_prob)
    if p.shape != (n,):
        raise InputError(f"hair_prob must be ({n},) for {n} vertices, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise InputError("hair_prob holds non-finite values")
    if n and (p.min() < 0 or p.max() > 1):
        raise InputError(f"hair_prob must lie in [0, 1], got range [{p.min():.4g}, {p.max():.4g}]")
    o = np.asarray(orientation)
    if o.shape != (n, 3):
        raise InputError(f"orientation must be ({n}, 3) for {n} vertices, got shape {o.shape}")
    if not np.isfinite(o).all():
        raise InputError("orientation holds non-finite values")
    return v, f, p.astype(np.float64), o


def _majority_filter(is_hair: np.ndarray, adjacency, degree: np.ndarray, passes: int) -> np.ndarray:
    """``passes`` majority passes over face labels (F,) bool; adjacency (F, F) counts shared
    edges, degree (F,) its row sums. Each pass flips hair faces first, then non-hair faces."""
    for _ in range(passes):
        n_hair = adjacency @ is_hair.astype(np.float64)
        is_hair = is_hair & (degree - n_hair < 2)
        n_hair = adjacency @ is_hair.astype(np.float64)
        is_hair = is_hair | (n_hair >= 2)
    return is_hair


def _fill_holes(is_hair: np.ndarray, faces: np.ndarray, n_vertices: int, areas: np.ndarray, adjacency,
                degree: np.ndarray, max_area: float) -> np.ndarray:
    other = np.flatnonzero(~is_hair)
    if len(other) == 0 or len(other) == len(is_hair):
        return is_hair
    labels = connected_components(faces[other], n_vertices)
    k = int(labels.max()) + 1
    area = np.bincount(labels, areas[other], minlength=k)
    # Degree < 3: an edge of the face is held by no other face (the mesh is open there), so the
    # region is not enclosed by hair; an enclosed region must also touch hair at all (a separate
    # closed component without hair is not a hole).
    is_open = np.bincount(labels, degree[other] < 3, minlength=k) > 0
    touches = np.bincount(labels, (adjacency @ is_hair.astype(np.float64))[other] > 0, minlength=k) > 0
    fill = ~is_open & touches & (area < max_area)
    out = is_hair.copy()
    out[other[fill[labels]]] = True
    return out


def _drop_islands(is_hair: np.ndarray, faces: np.ndarray, n_vertices: int, areas: np.ndarray,
                  min_share: float) -> np.ndarray:
    hair = np.flatnonzero(is_hair)
    if len(hair) == 0:
        return is_hair
    labels = connected_components(faces[hair], n_vertices)
    area = np.bincount(labels, areas[hair])
    keep = (area >= min_share * area.sum()) | (area == area.max())
    out = is_hair.copy()
    out[hair[~keep[labels]]] = False
    return out


def hair_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    hair_prob: np.ndarray,
    orientation: np.ndarray,
    threshold: float = 0.5,
    min_island_share: float = 0.02,
    min_hole_share: float = 0.002,
    boundary_smoothing: int = 2,
) -> HairSurface:
    """The hair's outer surface cut from a head mesh (steps and reasons: module docstring).

    vertices (V, 3) head-mesh vertices; faces (F, 3) int into them; hair_prob (V,) hair
    probability per vertex in [0, 1]; orientation (V, 3) hair direction per vertex (any nonzero
    length, sign-free). threshold: a face is hair when its vertices' mean probability is ≥ this.
    min_island_share: hair components below this share of the hair area are dropped.
    min_hole_share: enclosed non-hair regions below this share of the hair area become hair.
    boundary_smoothing: majority-filter passes over the face labels (0 = none).

    Returns a :class:`HairSurface` (empty when no hair face remains). Raises InputError on
    malformed input (shapes, non-finite values, probabilities outside [0, 1], bad parameters, a
    zero-length orientation at a kept vertex).
    """
    v, f, p, o = _check_inputs(vertices, faces, hair_prob, orientation)
    threshold = _unit_interval("threshold", threshold)
    min_island_share = _unit_interval("min_island_share", min_island_share)
    min_hole_share = _unit_interval("min_hole_share", min_hole_share)
    if isinstance(boundary_smoothing, bool) or not isinstance(boundary_smoothing, (int, np.integer)) \
            or boundary_smoothing < 0:
        raise InputError(f"boundary_smoothing must be a non-negative integer, got {boundary_smoothing!r}")
    if len(f) == 0:
        return HairSurface.empty()

    n = len(v)
    is_hair = p[f].mean(axis=1) >= threshold
    if not is_hair.any():
        return HairSurface.empty()
    adjacency = face_adjacency(f, n)
    degree = np.asarray(adjacency.sum(axis=1)).reshape(-1)
    is_hair = _majority_filter(is_hair, adjacency, degree, int(boundary_smoothing))
    areas = face_areas(v, f)
    is_hair = _fill_holes(is_hair, f, n, areas, adjacency, degree, min_hole_share * areas[is_hair].sum())
    is_hair = _drop_islands(is_hair, f, n, areas, min_island_share)
    if not is_hair.any():
        return HairSurface.empty()

    sub_v, sub_f, index = submesh(v, f, is_hair)
    dirs = o[index].astype(np.float64)
    norm = np.linalg.norm(dirs, axis=1, keepdims=True)
    if (norm == 0).any():
        raise InputError(f"orientation has zero length at {int((norm == 0).sum())} hair vertices")
    return HairSurface(
        vertices=sub_v.astype(np.float32, copy=False),
        faces=sub_f,
        orientation=(dirs / norm).astype(np.float32),
        hair=p[index].astype(np.float32),
        vertex_index=index,
    )
