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

from panohair.extract.mesh import grid_axis, marching_cubes
from panohair.io.atomic import ensure_dir, write_bytes
from panohair.io.meshes import write_ply
from panohair.teachers.synthetic.fields import SyntheticHeads

TRUTH_BOUND = 0.6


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
