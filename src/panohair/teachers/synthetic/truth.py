"""Exact ground truth of a synthetic head, exported for checks from outside.

``DIR/truth/head.ply``: the full head surface (head ∪ hair), with per-vertex ``hair`` label and
true ``orientation`` (x, y, z; zero on skin). ``DIR/truth/hair_volume.ply``: the true hair volume,
{hair_sdf < 0} minus the head interior. Both are watertight (the neck, which leaves the grid, is
capped), in world coordinates. ``DIR/truth/fields.npz``: ``points``, ``normals`` and
``orientation`` (M, 3) on the hair part of the surface, and ``latent`` (512,).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from panohair.eval.metrics import angle3d_per_point_deg
from panohair.extract.mesh import grid_axis, marching_cubes
from panohair.io.atomic import ensure_dir, write_bytes
from panohair.io.meshes import write_ply
from panohair.teachers.synthetic.fields import SyntheticHeads

TRUTH_BOUND = 0.6


@torch.no_grad()
def onto_hair_surface(heads: SyntheticHeads, points: torch.Tensor, steps: int = 10) -> torch.Tensor:
    """Points (M, 3) of one head moved onto the hair's outer surface (hair_sdf = 0) by Newton
    steps along ∇hair_sdf: the surface point each one lies under → (M, 3). (About 1 % of a tight
    curl's points, where the hair's pieces meet in a crease, end up to a few mm short of it.)"""
    x = points.detach().clone()
    for _ in range(steps):
        s, g = (a[0] for a in heads.hair_sdf_grad(x[None]))
        # |∇| ≈ 1 nearly everywhere; the floor keeps a crease's small gradient from flinging a
        # point that is already on the surface across the head
        x = x - (s / g.pow(2).sum(-1).clamp_min(0.25))[:, None] * g
    return x


@torch.no_grad()
def carried_truth_angle(heads: SyntheticHeads, points: torch.Tensor) -> torch.Tensor:
    """Degrees (M,) between the true orientation at points (M, 3) inside one head's hair and the
    true orientation at the outer-surface point above each (:func:`onto_hair_surface`).

    Any orientation field carried into the volume from the hair's surface (the only place images
    show it) gives each interior point the orientation of some surface point; this one's is the
    exact orientation of the nearest, so the figure bounds what such a field can reach there.
    Curls make it grow with depth: the teacher's curl phase runs along ℓ, which includes the
    distance to the flow axis, so the curl under the surface is out of step with the one on it."""
    o = heads.orientation(points[None])[0]
    above = heads.orientation(onto_hair_surface(heads, points)[None])[0]
    return angle3d_per_point_deg(o, above)[0].to(points.dtype)


@torch.no_grad()
def exact_grids(heads: SyntheticHeads, resolution: int, bound: float = TRUTH_BOUND,
                chunk: int = 1 << 20) -> tuple[np.ndarray, np.ndarray]:
    """Total SDF and hair-volume SDF of one head on a resolution³ grid, indexed [x, y, z]."""
    ax = torch.from_numpy(grid_axis(resolution, bound)).float()
    xx, yy, zz = torch.meshgrid(ax, ax, ax, indexing="ij")
    pts = torch.stack([xx, yy, zz], -1).reshape(1, -1, 3)
    total, volume = [], []
    for p in pts.split(chunk, dim=1):
        head, hair = heads.sdf_parts(p)
        total.append(heads.sdf(p))
        volume.append(torch.maximum(hair, -head))
    shape = (resolution,) * 3
    return (torch.cat(total, 1).reshape(shape).numpy(), torch.cat(volume, 1).reshape(shape).numpy())


def export_truth(heads: SyntheticHeads, z: torch.Tensor, out: Path, resolution: int = 256) -> dict:
    """Write the truth folder for a single head (len(heads) == 1). Returns counts."""
    out = ensure_dir(Path(out))
    total, volume = exact_grids(heads, resolution)
    head_v, head_f = marching_cubes(total, TRUTH_BOUND)
    vol_v, vol_f = marching_cubes(volume, TRUTH_BOUND)
    pts = torch.from_numpy(head_v)[None]
    label = heads.hair_label(pts)[0].numpy()
    orient = heads.orientation(pts)[0].detach().numpy() * label[:, None]
    normals = heads.normal(pts)[0].detach().numpy()
    comment = "panohair synthetic teacher truth; world frame y up, face toward +z, PanoHead units"
    write_ply(out / "head.ply", head_v, head_f, {"hair": label, "orientation": orient}, comment)
    write_ply(out / "hair_volume.ply", vol_v, vol_f, None, comment)
    hair = label > 0.5
    buf = io.BytesIO()
    np.savez_compressed(buf, points=head_v[hair], normals=normals[hair], orientation=orient[hair],
                        latent=z.detach().cpu().numpy().reshape(-1))
    write_bytes(out / "fields.npz", buf.getvalue())
    return {"head_vertices": len(head_v), "head_faces": len(head_f), "hair_volume_vertices": len(vol_v),
            "hair_volume_faces": len(vol_f), "hair_surface_points": int(hair.sum())}
