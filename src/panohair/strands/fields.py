"""Fields on box grids that strand growth samples: the hair volume and the orientation field.

:class:`GridField` holds values on a box lattice (origin + spacing · (i, j, k)) and samples them
trilinearly, with gradients, in torch — the hair volume's field G_h (negative inside) is one.

:class:`OrientationField` carries the student's orientations from the outer hair surface into the
volume: every lattice node in and around the volume gets the principal direction of the structure
tensor Σ w·o oᵀ of its nearest hair-surface vertices (Gaussian weights), so it is sign-free like the
orientations themselves. Sampling is trilinear after flipping each corner vector to agree with a
reference direction (the strand's current heading): a line field has no sign to interpolate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from scipy.spatial import cKDTree
from torch import Tensor

__all__ = ["GridField", "OrientationField", "orientation_field", "surface_distance"]


@dataclass
class GridField:
    """values (C, X, Y, Z) float32 at origin (3,) + spacing · (i, j, k); sampled with clamping."""

    values: Tensor
    origin: Tensor
    spacing: float

    @classmethod
    def from_numpy(cls, values: np.ndarray, origin, spacing: float, device=None) -> GridField:
        v = torch.as_tensor(np.asarray(values, np.float32), device=device)
        if v.ndim == 3:
            v = v[None]
        return cls(v, torch.as_tensor(np.asarray(origin, np.float32), device=device), float(spacing))

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.values.shape[1:])

    def _normalised(self, points: Tensor) -> Tensor:
        size = torch.tensor(self.shape, dtype=points.dtype, device=points.device) - 1
        return 2.0 * (points - self.origin.to(points)) / (self.spacing * size.clamp_min(1)) - 1.0

    def __call__(self, points: Tensor) -> Tensor:
        """Trilinear values at points (M, 3) → (M, C) (M when C = 1); differentiable in points."""
        g = self._normalised(points).reshape(1, -1, 1, 1, 3)
        # grid_sample reads a point's (x, y, z) as (W, H, D) indices of a (N, C, D, H, W) input.
        vol = self.values.permute(0, 3, 2, 1)[None]  # (1, C, Z, Y, X)
        out = F.grid_sample(vol.to(points.dtype), g, mode="bilinear", padding_mode="border", align_corners=True)
        out = out.reshape(self.values.shape[0], -1).t()
        return out[:, 0] if out.shape[1] == 1 else out

    def gradient(self, points: Tensor) -> Tensor:
        """∇ of the (single-channel) field at points (M, 3) → (M, 3), by central differences of
        the trilinear interpolant (half a voxel apart)."""
        h = 0.5 * self.spacing
        eye = torch.eye(3, dtype=points.dtype, device=points.device) * h
        cols = [(self(points + e) - self(points - e)) / (2 * h) for e in eye]
        return torch.stack(cols, -1)


ORIENTATION_CHUNK = 1 << 18
"""Points per pass of :class:`OrientationField` (its corner tensors: about 25 MB each)."""

_CORNER_BITS = torch.tensor([[(c >> 2) & 1, (c >> 1) & 1, c & 1] for c in range(8)])
"""(8, 3) the lattice offsets of a cell's corners, corner c = (c₂, c₁, c₀) in binary."""


@dataclass
class OrientationField:
    """Unit line directions vectors (X, Y, Z, 3) on a lattice (sign arbitrary per node)."""

    vectors: Tensor
    origin: Tensor
    spacing: float

    def __call__(self, points: Tensor, reference: Tensor, chunk: int = ORIENTATION_CHUNK) -> Tensor:
        """Directions (M, 3) at points (M, 3), signed to agree with reference (M, 3).

        The eight corners are gathered at once from the flattened lattice and summed in corner
        order (the same rounding as one corner at a time, which cost twice as long in growth).
        Points are taken ``chunk`` at a time: every point's direction is computed on its own, so
        the result is the same to the bit, and the (M, 8, 3) corner tensors stay bounded (the
        optimisation reads all 9.9 M segment midpoints of 100,000 strands at once)."""
        if points.shape[0] > chunk:
            return torch.cat([self(p, r, chunk) for p, r in zip(points.split(chunk), reference.split(chunk))])
        dims = torch.tensor(self.vectors.shape[:3], device=points.device)
        f = (points - self.origin.to(points)) / self.spacing
        f = torch.minimum(f.clamp_min(0), (dims - 1).to(f))
        i0 = torch.minimum(f.floor().long(), dims - 2).clamp_min(0)
        w = f - i0.to(f)
        bits = _CORNER_BITS.to(points.device)  # (8, 3)
        strides = torch.tensor([dims[1] * dims[2], dims[2], 1], device=points.device)
        flat = ((i0 * strides).sum(-1)[:, None] + (bits * strides).sum(-1)).reshape(-1)
        v = self.vectors.reshape(-1, 3)[flat].reshape(-1, 8, 3).to(points)
        sign = torch.where((v * reference[:, None]).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(points)
        wt = torch.prod(torch.where(bits.bool(), w[:, None], 1 - w[:, None]), dim=-1, keepdim=True)
        terms = wt * sign * v
        out = torch.zeros_like(points)
        for corner in range(8):
            out = out + terms[:, corner]
        # Off the field's band every corner is zero: keep going straight.
        empty = out.norm(dim=-1, keepdim=True) < 1e-6
        return F.normalize(torch.where(empty, reference, out), dim=-1, eps=1e-12)


def orientation_field(surface_points: np.ndarray, surface_orientations: np.ndarray, inside: GridField,
                      spacing: float = 0.005, k: int = 6, sigma: float = 0.008,
                      band: float | None = None) -> OrientationField:
    """The orientation field on a lattice over ``inside``'s box (see the module docstring).

    surface_points, surface_orientations: (S, 3) the hair surface's vertices and orientations;
    inside: the hair volume field (negative inside); nodes with G_h < band (default: one lattice
    spacing) get a direction, the others a zero vector (sampling there falls back to the
    reference direction). The principal direction of each node's structure tensor comes from three
    power iterations started at its nearest vertex's orientation (the tensor is a sum of a few
    nearly parallel lines, so this converges at once; it replaces a batched eigendecomposition
    that cost most of the time).
    """
    band = spacing if band is None else band
    dims = np.maximum(np.ceil((np.array(inside.shape) - 1) * inside.spacing / spacing).astype(int) + 1, 2)
    origin = inside.origin.cpu().numpy().astype(np.float64)
    axes = [origin[i] + spacing * np.arange(dims[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)
    with torch.no_grad():
        near = inside(torch.from_numpy(grid)).numpy() < band
    out = np.zeros((len(grid), 3), np.float32)
    if near.any() and len(surface_points):
        kk = min(k, len(surface_points))
        dist, idx = cKDTree(surface_points).query(grid[near], k=kk, workers=-1)
        dist, idx = dist.reshape(len(dist), kk), idx.reshape(len(idx), kk)
        o = surface_orientations[idx].astype(np.float32)  # (Q, k, 3)
        w = (np.exp(-0.5 * (dist / sigma) ** 2) + 1e-12).astype(np.float32)
        v = o[:, 0]
        for _ in range(3):  # power iteration on Σ w o oᵀ: v ← Σ w (o·v) o
            v = np.einsum("qk,qk,qki->qi", w, np.einsum("qki,qi->qk", o, v), o)
            v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        out[near] = v
    vectors = torch.from_numpy(out.reshape(*dims, 3))
    return OrientationField(vectors, torch.from_numpy(origin.astype(np.float32)), float(spacing))


def surface_distance(sdf: np.ndarray, spacing: float) -> np.ndarray:
    """Unsigned distance (X, Y, Z) float32, in world units, to the zero level set of a sampled
    field sdf (X, Y, Z) (lattice step ``spacing``).

    Why not |sdf|: a distilled student's "SDF" is not a distance — at its surface |∇s| has median
    4.0 and 5–95 % range 1.5–18 (shipped student, seeds 1000–1002; the occupancy term steepens it) and
    the extraction grid only interpolates it away from the surface — so a band "within 2 cm of
    the outer surface" or a strand keeping its depth under it would follow a warped measure.
    Here: at the voxels beside a sign change, the first-order distance |s| / |∇s| (central
    differences, capped at one voxel); elsewhere the distance to the nearest such voxel plus that
    voxel's own distance (exact for a plane, since the nearest one lies on the same side). No
    sign change: every value is the lattice's diagonal.
    """
    sdf = np.asarray(sdf, np.float32)
    neg = sdf < 0
    edge = np.zeros(sdf.shape, bool)
    for ax in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[ax], hi[ax] = slice(0, -1), slice(1, None)
        change = neg[tuple(lo)] != neg[tuple(hi)]
        edge[tuple(lo)] |= change
        edge[tuple(hi)] |= change
    if not edge.any():
        return np.full(sdf.shape, np.float32(spacing * np.linalg.norm(sdf.shape)), np.float32)
    idx = np.nonzero(edge)
    grad_sq = np.zeros(len(idx[0]), np.float32)
    for ax in range(3):
        up, down = list(idx), list(idx)
        up[ax] = np.minimum(idx[ax] + 1, sdf.shape[ax] - 1)
        down[ax] = np.maximum(idx[ax] - 1, 0)
        grad_sq += ((sdf[tuple(up)] - sdf[tuple(down)]) / ((up[ax] - down[ax]) * spacing)) ** 2
    own = np.zeros(sdf.shape, np.float32)
    own[idx] = np.minimum(np.abs(sdf[idx]) / np.maximum(np.sqrt(grad_sq), 1e-6), spacing)
    dist, nearest = ndimage.distance_transform_edt(~edge, sampling=spacing, return_indices=True)
    out = dist.astype(np.float32)
    del dist
    out += own[nearest[0], nearest[1], nearest[2]]
    return out
