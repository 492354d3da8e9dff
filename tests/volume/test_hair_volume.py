"""The hair volume on an analytic head: a sphere (the head) under a spherical hair cap."""

import numpy as np
import pytest
from _hair_cap import Y0, R, T
from _hair_cap import analytic_head as _analytic_head
from _hair_cap import sphere_scalp as _sphere_scalp

from panohair.errors import InputError
from panohair.extract.mesh import is_manifold, is_watertight
from panohair.volume.hair_volume import hair_volume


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


def test_the_distance_lattice_steps_two_voxels_at_512_and_keeps_the_volume(monkeypatch):
    import panohair.volume.hair_volume as hv
    from panohair.volume.hair_volume import coarse_stride

    assert coarse_stride(1.5 / 511) == 2 and coarse_stride(1.5 / 255) == 1  # 512³ and 256³ over ±0.75
    head = _analytic_head(300)  # 2.7 mm voxels: the lattice takes every second one
    coarse = hair_volume(head, _sphere_scalp())
    monkeypatch.setattr(hv, "COARSE_SPACING", 1e-6)
    full = hair_volume(head, _sphere_scalp())
    assert (coarse.stats["coarse_stride"], full.stats["coarse_stride"]) == (2, 1)
    ious = []
    for vol in (coarse, full):
        occ, truth = vol.occupancy(), _truth(vol)
        ious.append((occ & truth).sum() / (occ | truth).sum())
        assert is_watertight(vol.faces) and is_manifold(vol.faces, len(vol.vertices))
    assert min(ious) > 0.9 and abs(ious[0] - ious[1]) < 0.005, ious
    assert coarse.occupancy().sum() == pytest.approx(full.occupancy().sum(), rel=0.01)
