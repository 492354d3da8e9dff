"""The hair volume on an analytic head: a sphere (the head) under a spherical hair cap."""

import numpy as np
import pytest
import torch

from panohair.errors import InputError
from panohair.extract.grid import GridSpec, dense_sdf_grid
from panohair.extract.head import HeadMesh
from panohair.extract.mesh import is_manifold, is_watertight, marching_cubes
from panohair.volume.hair_volume import hair_volume
from panohair.volume.scalp import ScalpModel

R, T, Y0 = 0.2, 0.03, 0.05  # head radius, hair thickness, the cap's lower edge


def _cap_sdf(p: torch.Tensor) -> torch.Tensor:
    r = torch.linalg.vector_norm(p, dim=-1)
    return torch.maximum(r - (R + T), Y0 - p[..., 1])


def _head_sdf(p: torch.Tensor) -> torch.Tensor:
    return torch.minimum(torch.linalg.vector_norm(p, dim=-1) - R, _cap_sdf(p))


def _analytic_head(resolution: int = 128, labels=None) -> HeadMesh:
    spec = GridSpec(resolution, 0.4)
    grid = dense_sdf_grid(_head_sdf, spec)
    v, f = marching_cubes(grid, spec.bound)
    hair = (_cap_sdf(torch.from_numpy(v)) < 0.5 * spec.spacing).float().numpy() if labels is None else labels(v)
    return HeadMesh(v, f, hair, np.zeros_like(v), grid, spec)


def _sphere_scalp(radius: float = R) -> ScalpModel:
    def sdf(p: np.ndarray) -> np.ndarray:
        return (np.linalg.norm(p, axis=1) - radius).astype(np.float32)

    empty = np.zeros((0, 3))
    return ScalpModel(empty.astype(np.float32), empty.astype(np.int64), np.zeros(0, bool),
                      np.zeros((0, 2), np.float32), sdf, "sphere")


def _truth(vol) -> np.ndarray:
    occ = vol.occupancy()
    axes = [vol.origin[i] + vol.spacing * np.arange(n) for i, n in enumerate(occ.shape)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    return (r > R) & (r < R + T) & (y > Y0)


def test_volume_of_a_hair_cap_matches_the_analytic_shell():
    vol = hair_volume(_analytic_head(), _sphere_scalp())
    occ, truth = vol.occupancy(), _truth(vol)
    iou = (occ & truth).sum() / (occ | truth).sum()
    assert iou > 0.85
    assert is_watertight(vol.faces) and is_manifold(vol.faces, len(vol.vertices))
    assert vol.stats["components"] == 1
    # its enclosed volume matches the shell's (a spherical cap of a thick shell)
    from panohair.extract.mesh import signed_volume

    def cap(rad):  # volume of the ball part above y = Y0
        h = rad - Y0
        return np.pi * h * h * (3 * rad - h) / 3

    assert signed_volume(vol.vertices, vol.faces) == pytest.approx(cap(R + T) - cap(R), rel=0.1)


def test_a_head_model_smaller_than_the_head_keeps_the_skull_under_the_hair():
    # The extrusion reaches at most `depth` inward: a head model 2 cm too small leaves a 2 cm
    # layer of skull in the volume, never more.
    vol = hair_volume(_analytic_head(), _sphere_scalp(R - 0.02), depth=0.08)
    occ = vol.occupancy()
    axes = [vol.origin[i] + vol.spacing * np.arange(n) for i, n in enumerate(occ.shape)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    assert occ[(r < R - 0.02 - 2 * vol.spacing)].sum() == 0
    assert occ[(r > R - 0.015) & (r < R - 0.005) & (y > Y0 + 0.05)].mean() > 0.95


def test_no_hair_gives_an_empty_volume_and_bad_depth_is_refused():
    head = _analytic_head(64, labels=lambda v: np.zeros(len(v), np.float32))
    vol = hair_volume(head, _sphere_scalp())
    assert len(vol.vertices) == 0 and len(vol.faces) == 0
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="depth"):
            hair_volume(_analytic_head(64), _sphere_scalp(), depth=bad)
