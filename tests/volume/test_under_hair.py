"""The universal fit's head model shrunk under the hair: an analytic hair cap over sphere heads."""

import numpy as np
import pytest
from _hair_cap import Y0, R, T
from _hair_cap import analytic_head as _analytic_head
from _hair_cap import sphere_scalp_mesh

from panohair.errors import InputError
from panohair.volume.hair_volume import hair_volume
from panohair.volume.under_hair import MIN_HAIR_THICKNESS, depth_under_surface, fit_under_hair


def _shell_iou(vol, inner: float) -> float:
    occ = vol.occupancy()
    axes = [vol.origin[i] + vol.spacing * np.arange(n) for i, n in enumerate(occ.shape)]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    truth = (r > inner) & (r < R + T) & (y > Y0)
    return float((occ & truth).sum() / (occ | truth).sum())


def test_depth_under_surface_is_signed_distance_to_the_mesh():
    head = _analytic_head()
    pts = np.array([[0.0, R + T - 0.01, 0.0], [0.0, R + T + 0.02, 0.0], [0.0, 0.0, 0.1]], np.float32)
    depth, _ = depth_under_surface(head, pts)
    h = head.spec.spacing
    assert depth[0] == pytest.approx(0.01, abs=h)  # 1 cm under the hair's top
    assert depth[1] == pytest.approx(-0.02, abs=h)  # 2 cm above it: outside, negative
    assert depth[2] == pytest.approx(R - 0.1, abs=h)  # inside the head, 10 cm from the sphere


def test_a_model_that_lies_deep_enough_is_left_alone():
    head, model = _analytic_head(), sphere_scalp_mesh(R)  # the true head: the hair is 3 cm thick over it
    assert fit_under_hair(model, head) is model


def test_a_model_bigger_than_the_hair_is_shrunk_under_it_and_gives_a_hair_volume():
    head = _analytic_head()
    big = sphere_scalp_mesh(R + T + 0.01)  # its scalp 1 cm above the hair's outer surface
    assert len(hair_volume(head, big).faces) == 0  # the universal fit alone: no hair left
    fitted = fit_under_hair(big, head)
    radius = fitted.shrink * (R + T + 0.01)
    h = head.spec.spacing
    # the largest sphere whose scalp lies MIN_HAIR_THICKNESS under the outer surface (to within
    # the mesh's voxel, which the depth is measured on; SHALLOW_SHARE of the scalp may sit shallower)
    assert R + T - MIN_HAIR_THICKNESS - 1.5 * h < radius < R + T - MIN_HAIR_THICKNESS + 0.5 * h
    np.testing.assert_allclose(fitted.vertices, fitted.shrink * big.vertices, rtol=1e-5, atol=1e-7)
    vol = hair_volume(head, fitted)
    assert len(vol.faces) > 0 and _shell_iou(vol, radius) > 0.8


def test_scaling_keeps_the_sdf_and_vertices_together_and_refuses_bad_factors():
    model = sphere_scalp_mesh(0.2)
    assert model.scaled(1.0) is model
    half = model.scaled(0.5)
    assert half.shrink == 0.5 and half.scaled(0.5).shrink == 0.25
    # the SDF moves with the vertices: at each scaled vertex, k times the original's value there
    np.testing.assert_allclose(half.head_sdf(half.vertices), 0.5 * model.head_sdf(model.vertices), atol=1e-7)
    np.testing.assert_allclose(half.head_sdf(np.zeros((1, 3), np.float32)), [-0.1], atol=1e-6)
    for bad in (0.0, -0.5, 1.5, float("nan")):
        with pytest.raises(InputError, match="shrink factor"):
            model.scaled(bad)
