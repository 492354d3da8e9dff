"""Solids from triangle meshes: closing open boundaries, inside/outside grids, signed distances.

A user's head model (FLAME) is a triangle mesh, open at the neck; the hair-volume boolean needs its
solid as a signed distance. We close each boundary loop with a fan, voxelise by ray parity along
+z (one ray per grid column, through the column centre nudged off any shared edge), and take the
signed Euclidean distance transform of the occupancy — exact to about one voxel, which is what a
voxel boolean can use anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from panohair.extract.mesh import check_faces

__all__ = ["SignedDistanceGrid", "close_boundary_loops", "inside_grid", "mesh_signed_distance"]

# Irrational fractions of a voxel: no column centre lies exactly on a mesh edge or vertex, so no
# ray crosses a shared edge twice or slips between two triangles.
_RAY_NUDGE = (0.1234567 * np.sqrt(2.0) % 0.1, 0.0765432 * np.sqrt(3.0) % 0.1)


def close_boundary_loops(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Cap every boundary loop with a fan around its centroid.

    vertices (V, 3), faces (F, 3) consistently oriented. Returns (vertices (V + L, 3), faces
    (F + Σ loop lengths, 3), L loops) with the caps wound like the rest: boundary edge a→b gets the
    cap face (b, a, centroid). A closed mesh comes back unchanged (L = 0).
    """
    faces, n = check_faces(faces, len(vertices))
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = directed[:, 0] * n + directed[:, 1]
    rev = directed[:, 1] * n + directed[:, 0]
    boundary = directed[~np.isin(rev, key)]
    if len(boundary) == 0:
        return vertices, faces, 0
    succ = {int(a): int(b) for a, b in boundary}
    new_v, new_f = [np.asarray(vertices, np.float32)], [faces]
    index, loops = len(vertices), 0
    while succ:
        start, cur = succ.popitem()
        ring = [start]
        # Follow a→b until the loop closes; a non-manifold boundary vertex can end a walk early,
        # and whatever chain was collected is capped without bridging its two ends.
        while cur != start and cur in succ:
            ring.append(cur)
            cur = succ.pop(cur)
        closed = cur == start
        if not closed:
            ring.append(cur)
        r = np.array(ring, np.int64)
        a, b = r, np.roll(r, -1)
        if not closed:
            a, b = a[:-1], b[:-1]
        new_v.append(np.asarray(vertices, np.float32)[r].mean(0, keepdims=True))
        new_f.append(np.stack([b, a, np.full_like(a, index)], 1))
        index += 1
        loops += 1
    return np.concatenate(new_v), np.concatenate(new_f), loops


def inside_grid(vertices: np.ndarray, faces: np.ndarray, origin, spacing: float,
                shape: tuple[int, int, int], chunk: int = 4096) -> np.ndarray:
    """(X, Y, Z) bool occupancy of a closed mesh: voxel (i, j, k) at origin + spacing·(i, j, k) is
    inside when a ray from it toward −z crosses the surface an odd number of times."""
    faces, _ = check_faces(faces, len(vertices))
    origin = np.asarray(origin, np.float64)
    nx, ny, nz = shape
    # Grid coordinates of the vertices, shifted so that column centres sit at integer + nudge.
    g = (np.asarray(vertices, np.float64) - origin) / spacing
    g[:, 0] -= _RAY_NUDGE[0]
    g[:, 1] -= _RAY_NUDGE[1]
    toggles = np.zeros((nx, ny, nz + 1), np.int32)
    tri = g[faces]  # (F, 3, 3)
    lo = np.ceil(tri[..., :2].min(1)).astype(np.int64)
    hi = np.floor(tri[..., :2].max(1)).astype(np.int64)
    keep = np.all(hi >= lo, 1) & (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < nx) & (lo[:, 1] < ny)
    tri, lo, hi = tri[keep], lo[keep], hi[keep]
    span = hi - lo + 1
    order = np.argsort(span.max(1))  # similar sizes together: little padding per chunk
    tri, lo, span = tri[order], lo[order], span[order]
    for s in range(0, len(tri), chunk):
        t, l, sp = tri[s:s + chunk], lo[s:s + chunk], span[s:s + chunk]
        w = int(sp.max())
        oi, oj = np.meshgrid(np.arange(w), np.arange(w), indexing="ij")
        ci = l[:, 0, None, None] + oi  # (T, w, w) candidate columns
        cj = l[:, 1, None, None] + oj
        valid = (oi < sp[:, 0, None, None]) & (oj < sp[:, 1, None, None])
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        # Barycentric coordinates of the column centre in the triangle's xy projection.
        v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        px = ci - a[:, 0, None, None]
        py = cj - a[:, 1, None, None]
        with np.errstate(divide="ignore", invalid="ignore"):  # den = 0: edge-on, never a hit
            u = (px * v1[:, 1, None, None] - py * v1[:, 0, None, None]) / den[:, None, None]
            v = (v0[:, 0, None, None] * py - v0[:, 1, None, None] * px) / den[:, None, None]
            hit = valid & (u >= 0) & (v >= 0) & (u + v <= 1) & (den[:, None, None] != 0)
            hit &= (ci >= 0) & (ci < nx) & (cj >= 0) & (cj < ny)
            zc = a[:, 2, None, None] + u * (b[:, 2] - a[:, 2])[:, None, None] + v * (c[:, 2] - a[:, 2])[:, None, None]
        k = np.clip(np.ceil(zc[hit]), 0, nz).astype(np.int64)  # first voxel above the crossing
        np.add.at(toggles, (ci[hit], cj[hit], k), 1)
    return (np.cumsum(toggles[..., :nz], axis=2) % 2).astype(bool)


@dataclass
class SignedDistanceGrid:
    """A signed distance (negative inside) sampled at origin + spacing·(i, j, k); values (X, Y, Z)."""

    values: np.ndarray
    origin: np.ndarray
    spacing: float

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Trilinear SDF at world points (M, 3) → (M,); outside the grid, the border value plus
        the distance to the grid box (so far points are far outside)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        idx = (p - self.origin) / self.spacing
        top = np.array(self.values.shape, np.float64) - 1
        clamped = np.clip(idx, 0, top)
        out = ndimage.map_coordinates(self.values, clamped.T, order=1, mode="nearest")
        outside = np.linalg.norm((idx - clamped) * self.spacing, axis=1)
        return (out + outside).astype(np.float32)


def mesh_signed_distance(vertices: np.ndarray, faces: np.ndarray, spacing: float,
                         pad: float = 0.02) -> SignedDistanceGrid:
    """Signed distance grid of a mesh's solid (boundary loops capped first), over its bounding box
    plus ``pad``, at ``spacing``. Exact to about one voxel."""
    v, f, _ = close_boundary_loops(np.asarray(vertices, np.float32), faces)
    lo = v.min(0) - pad
    shape = tuple(int(np.ceil(s / spacing)) + 1 for s in (v.max(0) + pad - lo))
    inside = inside_grid(v, f, lo, spacing, shape)
    # Half a voxel toward the boundary: the surface lies between an inside and an outside voxel.
    d_out = ndimage.distance_transform_edt(~inside) - 0.5
    d_in = ndimage.distance_transform_edt(inside) - 0.5
    values = np.where(inside, -d_in, d_out).astype(np.float32) * spacing
    return SignedDistanceGrid(values, lo.astype(np.float64), float(spacing))
