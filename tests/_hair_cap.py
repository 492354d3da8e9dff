"""An analytic head for extraction and strand tests: a sphere (the head) under a spherical hair cap."""

import numpy as np
import torch

from panohair.extract.grid import BoxGrid, GridSpec, dense_sdf_grid
from panohair.extract.head import HeadMesh
from panohair.extract.mesh import grid_axis, marching_cubes
from panohair.volume.scalp import ScalpModel

R, T, Y0 = 0.2, 0.03, 0.05  # head radius, hair thickness, the cap's lower edge


def cap_sdf(p: torch.Tensor) -> torch.Tensor:
    r = torch.linalg.vector_norm(p, dim=-1)
    return torch.maximum(r - (R + T), Y0 - p[..., 1])


def head_sdf(p: torch.Tensor) -> torch.Tensor:
    return torch.minimum(torch.linalg.vector_norm(p, dim=-1) - R, cap_sdf(p))


def analytic_head(resolution: int = 128, labels=None) -> HeadMesh:
    spec = GridSpec(resolution, 0.4)
    grid = dense_sdf_grid(head_sdf, spec)
    v, f = marching_cubes(grid, spec.bound)
    hair = (cap_sdf(torch.from_numpy(v)) < 0.5 * spec.spacing).float().numpy() if labels is None else labels(v)
    return HeadMesh(v, f, hair, np.zeros_like(v), BoxGrid.whole(grid, spec))


def sphere_scalp(radius: float = R) -> ScalpModel:
    def sdf(p: np.ndarray) -> np.ndarray:
        return (np.linalg.norm(p, axis=1) - radius).astype(np.float32)

    empty = np.zeros((0, 3))
    return ScalpModel(empty.astype(np.float32), empty.astype(np.int64), np.zeros(0, bool),
                      np.zeros((0, 2), np.float32), sdf, "sphere")


def sphere_scalp_mesh(radius: float = R) -> ScalpModel:
    """A meshed sphere head model about the origin (its centre), its scalp the faces above the
    cap's lower edge (marching cubes at 64³ over ±0.3: radius < 0.3)."""
    ax = grid_axis(64, 0.3)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    v, f = marching_cubes(np.sqrt(x * x + y * y + z * z) - radius, 0.3)
    return ScalpModel(v, f, v[f].mean(1)[:, 1] > Y0, np.zeros((len(v), 2), np.float32),
                      sphere_scalp(radius).head_sdf, "sphere", centre=(0.0, 0.0, 0.0))
