"""The head model enlarged toward visible skin that lies outside it: a sphere model under an "ear"."""

import numpy as np
import pytest
from _hair_cap import sphere_scalp_mesh

from panohair.volume.skin_offset import SKIN_CAP, SKIN_SIGMA, expand_to_skin, skin_offset_field

RADIUS = 0.18


def _patch(radius: float, centre_dir, half_angle: float, n: int = 400, seed: int = 0) -> np.ndarray:
    """n points (n, 3) on a sphere of ``radius`` within ``half_angle`` of the unit direction."""
    rng = np.random.default_rng(seed)
    d = np.asarray(centre_dir, np.float64) / np.linalg.norm(centre_dir)
    q = d + np.tan(half_angle) * rng.uniform(-1, 1, (4 * n, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = q[q @ d > np.cos(half_angle)][:n]
    return radius * q


def test_the_model_reaches_skin_that_lies_outside_it_and_stays_where_no_skin_says_otherwise():
    model = sphere_scalp_mesh(RADIUS)
    ear = _patch(RADIUS + 0.003, (1, 0, 0), 0.08)  # a bump 3 mm proud of the model, ~3 cm wide
    inside = _patch(RADIUS - 0.002, (0, 0, 1), 0.3, seed=1)  # skin inside the model: no shrinking
    out = expand_to_skin(model, np.concatenate([ear, inside]))
    assert out is not model
    # on the visible skin the new surface is within half a millimetre of it
    assert np.abs(out.head_sdf(ear.astype(np.float32))).max() < 5e-4
    # far from that skin (opposite side, and where the skin lay inside): unchanged
    far = np.array([[-RADIUS, 0, 0], [0, 0, RADIUS], [0, RADIUS, 0]], np.float32)
    np.testing.assert_allclose(out.head_sdf(far), model.head_sdf(far), atol=1e-6)
    # never smaller anywhere; past the skin's reach by 4σ the same
    rng = np.random.default_rng(2)
    probe = rng.uniform(-0.25, 0.25, (20000, 3)).astype(np.float32)
    assert (out.head_sdf(probe) <= model.head_sdf(probe) + 1e-6).all()
    # the offset carries on under the hair past the visible patch's edge, and fades
    edge = _patch(RADIUS, (1, 0, 0), 0.08 + SKIN_SIGMA / RADIUS, n=4000, seed=3)
    beyond = edge[edge[:, 0] < RADIUS * np.cos(0.08 + 0.5 * SKIN_SIGMA / RADIUS)]
    lift = model.head_sdf(beyond.astype(np.float32)) - out.head_sdf(beyond.astype(np.float32))
    assert 0.0005 < np.median(lift) < 0.003
    # the mesh moved with its SDF: its vertices lie on the new zero level
    assert np.abs(out.head_sdf(out.vertices)).max() < 5e-4
    assert out.skin_offset == pytest.approx(0.003, abs=5e-4)


def test_the_offset_is_capped_and_nothing_happens_without_skin_outside():
    model = sphere_scalp_mesh(RADIUS)
    assert expand_to_skin(model, _patch(RADIUS - 0.001, (1, 0, 0), 0.3)) is model
    assert expand_to_skin(model, np.zeros((0, 3))) is model
    far_out = _patch(RADIUS + 0.02, (0, 0, 1), 0.05)  # 2 cm outside: a label error, not a head
    delta = skin_offset_field(model, far_out)
    assert delta(far_out.astype(np.float32)).max() == pytest.approx(SKIN_CAP, rel=0.05)
