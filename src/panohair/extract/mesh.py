"""Marching cubes on SDF grids, in world coordinates, with outward-facing triangles.

Used for the student's head mesh and, on the synthetic teacher's exact fields, for the true meshes.
"""

from __future__ import annotations

import numpy as np
from skimage.measure import marching_cubes as _skimage_marching_cubes


def grid_axis(resolution: int, bound: float) -> np.ndarray:
    """The sample coordinates of one grid axis: ``resolution`` points spanning [-bound, bound]."""
    return np.linspace(-bound, bound, resolution)


def marching_cubes(sdf: np.ndarray, bound: float, level: float = 0.0, close: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the ``level`` set of an SDF sampled on a cube grid.

    sdf: (R, R, R) with sdf[i, j, k] at (x_i, y_j, z_k), x_i = grid_axis(R, bound)[i]; negative
    inside. close: pad the grid with one layer of outside values so that shapes leaving the grid
    (a neck through the bottom face) are capped and the mesh is closed.
    Returns vertices (V, 3) float32 in world coordinates and faces (F, 3) int64 whose winding makes
    normals point outward (toward increasing SDF).
    """
    r = sdf.shape[0]
    if sdf.shape != (r, r, r):
        raise ValueError(f"sdf grid must be a cube (R, R, R), got {sdf.shape}")
    spacing = 2.0 * bound / (r - 1)
    vol = sdf.astype(np.float32)
    offset = -bound
    if close:
        pad = max(float(np.abs(vol).max()), spacing) + level
        vol = np.pad(vol, 1, constant_values=pad)
        offset -= spacing
    if not (vol.min() < level < vol.max()):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    verts, faces, _, _ = _skimage_marching_cubes(vol, level=level, spacing=(spacing,) * 3,
                                                 gradient_direction="ascent")
    verts = (verts + offset).astype(np.float32)
    faces = faces.astype(np.int64)
    if signed_volume(verts, faces) < 0:  # make the winding outward whatever skimage chose
        faces = faces[:, ::-1].copy()
    return verts, faces


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh; positive when the faces wind outward."""
    a, b, c = (verts[faces[:, k]].astype(np.float64) for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def is_watertight(faces: np.ndarray) -> bool:
    """Every edge is shared by exactly two faces, traversed once in each direction (a closed,
    consistently oriented, edge-manifold surface)."""
    if len(faces) == 0:
        return False
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    # Each directed edge at most once, and its reverse present.
    key = directed[:, 0].astype(np.int64) * (faces.max() + 1) + directed[:, 1]
    rkey = directed[:, 1].astype(np.int64) * (faces.max() + 1) + directed[:, 0]
    uniq, counts = np.unique(key, return_counts=True)
    if (counts != 1).any():
        return False
    return bool(np.isin(rkey, uniq, assume_unique=False).all())
