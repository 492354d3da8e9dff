"""Strand roots: evenly spread by area over the part of the scalp that the hair volume covers.

A scalp face is *covered* when the hair volume lies just above it (G_h < 0 at its centroid moved
one lift distance along the face normal). Roots are drawn by systematic sampling over the covered
faces' cumulative area — one random offset, then evenly spaced positions — so every face gets
⌊n·area share⌋ or ⌈…⌉ roots (stratified, no clumps), each at uniform barycentric coordinates in
its face. Rejection then removes the few roots whose own lift point misses the volume (a face
half covered).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from panohair.errors import require
from panohair.extract.mesh import face_areas, face_normals
from panohair.strands.fields import GridField
from panohair.volume.scalp import ScalpModel

__all__ = ["Roots", "sample_roots"]


@dataclass
class Roots:
    """positions (R, 3), normals (R, 3) unit outward scalp normals, face (R,) scalp face index,
    uv (R, 2) scalp UVs in [-1, 1]² (barycentric blend of the face's vertex UVs)."""

    positions: np.ndarray
    normals: np.ndarray
    face: np.ndarray
    uv: np.ndarray


def _covered(field: GridField, points: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return field(torch.from_numpy(points.astype(np.float32))).numpy() < 0


def sample_roots(scalp: ScalpModel, volume: GridField, count: int = 10_000, lift: float = 0.006,
                 seed: int = 0) -> Roots:
    """``count`` roots (fewer only when the covered scalp is tiny) on the covered scalp.

    scalp: the scalp model (its scalp faces); volume: the hair volume field G_h; lift: how far
    above the scalp the volume must be (world units; about two voxels of the 512³ grid).
    """
    require(1 <= count <= 1_000_000, f"strand count {count} is out of range [1, 1000000]")
    rng = np.random.default_rng(seed)
    v, f = scalp.vertices, scalp.faces
    normals = face_normals(v, f)
    centroids = v[f].mean(1)
    candidates = np.nonzero(scalp.scalp_faces)[0]
    covered = candidates[_covered(volume, centroids[candidates] + lift * normals[candidates])]
    if len(covered) == 0:
        empty = np.zeros((0, 3), np.float32)
        return Roots(empty, empty, np.zeros(0, np.int64), np.zeros((0, 2), np.float32))
    area = face_areas(v, f[covered])
    cum = np.cumsum(area)
    out_p, out_f, out_b = [], [], []
    need, tries = count, 0
    while need > 0 and tries < 4:
        # Systematic sampling: n evenly spaced positions along the cumulative area.
        n = int(np.ceil(need * (1.15 if tries else 1.0))) + 8 * tries
        pos = (rng.random() + np.arange(n)) / n * cum[-1]
        face = covered[np.minimum(np.searchsorted(cum, pos), len(covered) - 1)]
        r1, r2 = rng.random(n), rng.random(n)
        s = np.sqrt(r1)
        bary = np.stack([1 - s, s * (1 - r2), s * r2], 1).astype(np.float32)
        p = np.einsum("nk,nkd->nd", bary, v[f[face]])
        ok = _covered(volume, p + lift * normals[face])
        out_p.append(p[ok][:need])
        out_f.append(face[ok][:need])
        out_b.append(bary[ok][:need])
        need -= int(min(ok.sum(), need))
        tries += 1
    p, face, bary = np.concatenate(out_p), np.concatenate(out_f), np.concatenate(out_b)
    uv = np.einsum("nk,nkd->nd", bary, np.nan_to_num(scalp.uv[f[face]])).astype(np.float32)
    return Roots(p.astype(np.float32), normals[face], face.astype(np.int64), uv)
