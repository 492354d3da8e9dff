"""The closed hair volume G_h: the outer hair surface extruded toward the scalp, minus the head.

The paper extrudes the hair's outer surface toward the scalp, far enough to end inside the head
model, then voxelises the extrusion and the head and subtracts (voxels, because the extrusion is
not a valid manifold for a mesh boolean). We do the same on the extraction grid, with each solid as
a field that is negative inside, so that the boolean is a max and marching cubes gives a closed,
manifold mesh directly:

    E(x) = max( s(x),  d_hair(x) − d_skin(x),  d_hair(x) − D )      the extruded hair solid
    G_h(x) = max( E(x), −s_head(x) )                                  minus the head model

with s the student's SDF (inside the head-and-hair surface), d_hair / d_skin the distances to the
hair-labelled / other vertices of the head mesh, D the extrusion depth, s_head the scalp model's
head SDF. ``d_hair − d_skin < 0`` is the part of the interior that lies *under the hair*: the
sweep of the hair surface along its inward normals, whose side walls start at the hair boundary
and bisect the hair and skin regions — the extrusion's walls. ``d_hair < D`` bounds the sweep at
depth D ("far enough to land inside the head model": D must exceed the hair's thickness plus the
scalp model's error; 8 cm by default).

Everything runs on the crop of the grid around the hair (plus D), in bounded memory; the distances
are Euclidean distance transforms to the voxels that hold hair / skin vertices (marching-cubes
vertices are at most one voxel apart, so those voxels are the surface's).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage

from panohair.errors import InputError
from panohair.extract.grid import GridSpec
from panohair.extract.head import HeadMesh
from panohair.extract.mesh import is_watertight, marching_cubes_box
from panohair.volume.scalp import ScalpModel

__all__ = ["HairVolume", "coarse_stride", "hair_volume", "hair_volume_field"]

COARSE_SPACING = 0.0045
"""Target spacing (world units) of the lattice the distance fields are computed on."""


@dataclass
class HairVolume:
    """vertices (V, 3) float32 and faces (F, 3) int64 of the closed hair volume (empty when the
    head has no hair); field: the G_h values (X, Y, Z) on the crop; origin (3,) world position of
    field[0, 0, 0]; spacing: voxel size; stats: timings and counts."""

    vertices: np.ndarray
    faces: np.ndarray
    field: np.ndarray
    origin: np.ndarray
    spacing: float
    stats: dict = field(default_factory=dict)

    def occupancy(self) -> np.ndarray:
        """(X, Y, Z) bool: voxels inside the hair volume."""
        return self.field < 0


def coarse_stride(spacing: float) -> int:
    """Grid voxels per step of the distance-field lattice: the whole number nearest to
    COARSE_SPACING / spacing, at least 1 (1 at 256³, 2 at 512³)."""
    return max(1, int(round(COARSE_SPACING / spacing)))


def _crop(spec: GridSpec, points: np.ndarray, pad: float, stride: int) -> tuple[slice, slice, slice]:
    """Index slices of the grid around ``points`` ± pad, each of length ≡ 1 (mod stride) where
    the grid allows (so that the coarse lattice ends on the crop's last voxel)."""
    axis = spec.axis()
    r = spec.resolution
    lo = np.clip(np.searchsorted(axis, points.min(0) - pad, side="left"), 0, r - 1)
    hi = np.clip(np.searchsorted(axis, points.max(0) + pad, side="right"), 1, r)
    out = []
    for a, b in zip(lo.tolist(), hi.tolist()):
        extra = (-(b - a - 1)) % stride
        b2 = min(b + extra, r)
        a2 = max(a - (extra - (b2 - b)), 0)
        out.append(slice(a2, b2))
    return tuple(out)


def _distance_to_marks(shape: tuple[int, int, int], ijk: np.ndarray, spacing: float) -> np.ndarray:
    """Euclidean distance (world units) from every voxel of ``shape`` to the nearest marked voxel
    (ijk (M, 3) integer indices); +inf everywhere when nothing is marked."""
    if len(ijk) == 0:
        return np.full(shape, np.inf, np.float32)
    free = np.ones(shape, bool)
    free[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = False
    return (ndimage.distance_transform_edt(free) * spacing).astype(np.float32)


def _upsample(coarse: np.ndarray, stride: int, shape: tuple[int, int, int]) -> np.ndarray:
    """The coarse lattice's field (x, y, z), node a at voxel stride·a, trilinearly interpolated
    on every voxel of ``shape`` (voxels past the last node take its value). float32 (X, Y, Z)."""
    t = torch.from_numpy(np.ascontiguousarray(coarse, np.float32))[None, None]
    full = tuple(stride * (c - 1) + 1 for c in coarse.shape)
    if full != coarse.shape:
        # align_corners: voxel i reads coarse position i·(c − 1)/(full − 1) = i / stride exactly.
        t = F.interpolate(t, size=full, mode="trilinear", align_corners=True)
    pad = [n - f for n, f in zip(shape, full)]  # 0 … stride − 1: the crop can end between nodes
    if any(pad):
        t = F.pad(t, (0, pad[2], 0, pad[1], 0, pad[0]), mode="replicate")
    return t[0, 0].numpy()


def hair_volume_field(head: HeadMesh, scalp: ScalpModel, depth: float = 0.08,
                      threshold: float = 0.5) -> tuple[np.ndarray, np.ndarray, dict]:
    """G_h on the crop of ``head.spec`` around the hair: (field (X, Y, Z) float32, origin (3,), stats).

    head: the student's head mesh with its SDF grid; scalp: the head model (its ``head_sdf``);
    depth: extrusion depth D (world units); threshold: hair probability of a hair vertex.
    Returns an empty field (0, 0, 0) when no vertex is hair.

    d_hair and d_skin are Euclidean distance transforms to the voxels holding hair / skin vertices,
    on a lattice of about 4–6 mm (every second voxel at 512³), interpolated trilinearly: they only
    place the extrusion's side walls and its depth, which need no finer detail than that, while
    the outer surface keeps the full-resolution SDF.
    """
    if not (np.isfinite(depth) and depth > 0):
        raise InputError(f"extrusion depth must be a positive number, got {depth!r}")
    spec = head.spec
    h = spec.spacing
    is_hair = head.hair >= threshold
    if not is_hair.any():
        return np.zeros((0, 0, 0), np.float32), np.zeros(3, np.float32), {"hair_vertices": 0}
    t0 = time.perf_counter()
    # Rounded, not floored: at 512³ (h = 2.9 mm) the floor gave 1, and the distance transforms ran
    # on the full grid at twice the cost for the same volume (measured: IoU with the truth within
    # 0.001 on five seeds, 2.2× faster on the slowest).
    stride = coarse_stride(h)
    sx, sy, sz = _crop(spec, head.vertices[is_hair], depth + 2 * h * stride, stride)
    sdf = head.sdf.crop([a.start for a in (sx, sy, sz)], [a.stop for a in (sx, sy, sz)])
    axis = spec.axis()
    origin = np.array([axis[s.start] for s in (sx, sy, sz)], np.float32)

    # Distance fields on the coarse lattice of the crop (voxel ≈ vertex position / coarse spacing).
    hc = h * stride
    coarse_shape = tuple((n - 1) // stride + 1 for n in sdf.shape)
    ijk = np.rint((head.vertices - origin) / hc).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.array(coarse_shape)), axis=1)
    d_hair = _distance_to_marks(coarse_shape, ijk[inside & is_hair], hc)
    d_skin = _distance_to_marks(coarse_shape, ijk[inside & ~is_hair], hc)
    big = np.float32(depth + 1.0)
    # Trilinear on the crop's voxels: walls and bottom are linear in the two clipped distances,
    # so interpolating those two is interpolating them.
    near_hair = _upsample(np.minimum(d_hair, big), stride, sdf.shape)
    near_skin = _upsample(np.minimum(d_skin, big), stride, sdf.shape)

    # Outside the head-and-hair surface G_h ≥ s > 0 already; only voxels inside or within two
    # voxels of the surface need the other solids (elsewhere s keeps the sign marching cubes needs).
    idx = np.nonzero(sdf < 2 * h)
    hair_f = near_hair[idx]
    walls_f = hair_f - near_skin[idx]
    bottom_f = hair_f - np.float32(depth)
    del near_hair, near_skin
    pts = origin + h * np.stack(idx, 1).astype(np.float32)
    t2 = time.perf_counter()
    head_inside = -scalp.head_sdf(pts)
    t3 = time.perf_counter()
    out = np.maximum(sdf, h).astype(np.float32)
    out[idx] = np.maximum.reduce([sdf[idx], walls_f, bottom_f, head_inside])
    stats = {"hair_vertices": int(is_hair.sum()), "crop": list(out.shape), "crop_start": [sx.start, sy.start, sz.start],
             "coarse_stride": stride,
             "near_voxels": len(pts), "distance_seconds": t2 - t0, "scalp_sdf_seconds": t3 - t2}
    return out, origin, stats


def _component_volumes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from panohair.extract.mesh import connected_components

    labels = connected_components(faces, len(vertices))
    a, b, c = (vertices[faces[:, k]].astype(np.float64) for k in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return labels, np.bincount(labels, weights=vol)


def hair_volume(head: HeadMesh, scalp: ScalpModel, depth: float = 0.08, threshold: float = 0.5,
                min_component_share: float = 0.01) -> HairVolume:
    """The closed hair volume mesh of a head (module docstring).

    Components holding less than ``min_component_share`` of the total volume (slivers where the
    head model grazes the hair's inner side) are dropped; every remaining component is closed
    and outward-wound.
    """
    t0 = time.perf_counter()
    fld, origin, stats = hair_volume_field(head, scalp, depth, threshold)
    h = head.spec.spacing
    if fld.size == 0 or not (fld < 0).any():
        empty = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
        return HairVolume(*empty, fld, origin, h, {**stats, "seconds": time.perf_counter() - t0})
    verts, faces = marching_cubes_box(fld, origin, h)
    labels, volumes = _component_volumes(verts, faces)
    keep = volumes >= min_component_share * volumes.sum()
    if not keep.all():
        from panohair.extract.mesh import submesh

        verts, faces, _ = submesh(verts, faces, keep[labels])
    stats.update({"components": int(keep.sum()), "dropped_components": int((~keep).sum()),
                  "watertight": bool(is_watertight(faces)), "seconds": time.perf_counter() - t0})
    return HairVolume(verts, faces, fld, origin, h, stats)
