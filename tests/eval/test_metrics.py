"""Evaluation metrics on hand-made cases with known answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from panohair.eval.metrics import (
    EvalFigures,
    angle3d_deg,
    angle3d_per_point_deg,
    chamfer,
    hair_iou,
    markdown_table,
    projection_error,
    projection_error_per_view,
    projection_error_terms,
    tangential_error,
)
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD

# --------------------------------------------------------------------------------------------
# Hair IoU
# --------------------------------------------------------------------------------------------


def test_iou_known_masks():
    pred = torch.zeros(3, 4, 4, dtype=torch.bool)
    target = torch.zeros(3, 4, 4, dtype=torch.bool)
    # view 0: pred = left half, target = top half: inter 4, union 8 + 8 - 4 = 12 → 1/3
    pred[0, :, :2] = True
    target[0, :2, :] = True
    # view 1: identical → 1
    pred[1, 1:3, 1:3] = True
    target[1, 1:3, 1:3] = True
    # view 2: both empty → 1 by convention
    iou, mean = hair_iou(pred, target)
    assert iou.dtype == torch.float32 and iou.shape == (3,)
    assert torch.allclose(iou, torch.tensor([1 / 3, 1.0, 1.0]))
    assert mean == pytest.approx((1 / 3 + 2) / 3)


def test_iou_half_and_float_masks():
    pred = torch.zeros(1, 2, 4)
    target = torch.zeros(1, 2, 4)
    pred[0, :, :2] = 0.9  # 4 pixels
    target[0, :, :] = 0.7  # 8 pixels
    target[0, 0, 0] = 0.5  # not > 0.5: not hair
    iou, mean = hair_iou(pred, target)
    assert iou.item() == pytest.approx(3 / 8)
    target[0, 0, 0] = 0.6
    assert hair_iou(pred, target)[1] == pytest.approx(0.5)
    # threshold applies to both masks
    assert hair_iou(pred, target, threshold=0.8)[1] == pytest.approx(0.0)


def test_iou_one_empty_is_zero():
    pred = torch.zeros(1, 3, 3, dtype=torch.bool)
    target = torch.ones(1, 3, 3, dtype=torch.bool)
    assert hair_iou(pred, target)[1] == 0.0


def test_iou_shape_checks():
    with pytest.raises(ValueError):
        hair_iou(torch.zeros(2, 3, 3), torch.zeros(2, 3, 4))
    with pytest.raises(ValueError):
        hair_iou(torch.zeros(3, 3), torch.zeros(3, 3))


# --------------------------------------------------------------------------------------------
# L_proj
# --------------------------------------------------------------------------------------------

def _maps(n=2, h=8, w=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    theta = torch.rand(n, h, w, generator=g) * math.pi
    conf = torch.ones(n, h, w)
    hair = torch.ones(n, h, w, dtype=torch.bool)
    return theta, conf, hair


def test_lproj_identical_is_zero():
    theta, conf, hair = _maps()
    assert projection_error(theta, theta.clone(), conf, hair) == pytest.approx(0.0, abs=1e-12)


def test_lproj_pi_shift_is_zero():
    theta, conf, hair = _maps()
    assert projection_error(theta + math.pi, theta, conf, hair) == pytest.approx(0.0, abs=1e-6)
    assert projection_error(theta - math.pi, theta, conf, hair) == pytest.approx(0.0, abs=1e-6)


def test_lproj_45_degrees():
    theta, conf, hair = _maps()
    assert projection_error(theta + math.pi / 4, theta, conf, hair) == pytest.approx(math.pi / 4,
                                                                                     abs=1e-6)
    # 135° is a 45° error the other way round; 90° is the maximum error.
    assert projection_error(theta + 3 * math.pi / 4, theta, conf, hair) == pytest.approx(
        math.pi / 4, abs=1e-6)
    assert projection_error(theta + math.pi / 2, theta, conf, hair) == pytest.approx(
        math.pi / 2, abs=1e-6)


def test_lproj_wraps_near_zero_and_pi():
    pred = torch.tensor([[[0.05]]])
    gabor = torch.tensor([[[math.pi - 0.05]]])
    assert projection_error(pred, gabor, torch.ones(1, 1, 1), torch.ones(1, 1, 1)) == \
        pytest.approx(0.1, abs=1e-6)


def test_lproj_confidence_threshold_excludes_pixels():
    theta, conf, hair = _maps(n=1, h=2, w=2)
    pred = theta.clone()
    pred[0, 0, 0] += math.pi / 2  # one wrong pixel ...
    conf[0, 0, 0] = CONFIDENCE_THRESHOLD  # ... whose confidence is not above the threshold
    assert projection_error(pred, theta, conf, hair) == pytest.approx(0.0, abs=1e-12)
    conf[0, 0, 0] = CONFIDENCE_THRESHOLD + 1e-3
    assert projection_error(pred, theta, conf, hair) == pytest.approx(math.pi / 8, abs=1e-6)
    assert projection_error(pred, theta, conf, hair, threshold=0.999) == pytest.approx(
        0.0, abs=1e-12)


def test_lproj_hair_mask_and_valid_mask():
    theta, conf, hair = _maps(n=1, h=2, w=2)
    pred = theta + math.pi / 4
    pred[0, 1, 1] = theta[0, 1, 1] + math.pi / 2
    hair_f = torch.ones(1, 2, 2)
    assert projection_error(pred, theta, conf, hair_f) == pytest.approx(
        (3 * math.pi / 4 + math.pi / 2) / 4, abs=1e-6)
    hair_f[0, 1, 1] = 0.2  # float mask, not hair
    assert projection_error(pred, theta, conf, hair_f) == pytest.approx(math.pi / 4, abs=1e-6)
    valid = torch.tensor([[[True, False], [False, True]]])
    assert projection_error(pred, theta, conf, hair, valid) == pytest.approx(
        (math.pi / 4 + math.pi / 2) / 2, abs=1e-6)
    nothing = torch.zeros(1, 2, 2, dtype=torch.bool)
    assert math.isnan(projection_error(pred, theta, conf, hair, nothing))


def test_lproj_pooled_vs_per_view():
    # view 0: 1 hair pixel with error π/2; view 1: 3 hair pixels with error 0.
    gabor = torch.zeros(2, 2, 2)
    pred = torch.zeros(2, 2, 2)
    pred[0] = math.pi / 2
    hair = torch.zeros(2, 2, 2, dtype=torch.bool)
    hair[0, 0, 0] = True
    hair[1].view(-1)[:3] = True
    conf = torch.ones(2, 2, 2)
    pooled = projection_error(pred, gabor, conf, hair)
    per_view, mean = projection_error_per_view(pred, gabor, conf, hair)
    assert pooled == pytest.approx((math.pi / 2) / 4)
    assert torch.allclose(per_view, torch.tensor([math.pi / 2, 0.0]))
    assert mean == pytest.approx(math.pi / 4)
    sums, counts = projection_error_terms(pred, gabor, conf, hair)
    assert counts.tolist() == [1, 3]
    assert float(sums.sum() / counts.sum()) == pytest.approx(pooled)
    # a view without pixels is NaN per view and left out of the per-view mean
    hair[1] = False
    per_view, mean = projection_error_per_view(pred, gabor, conf, hair)
    assert math.isnan(per_view[1].item()) and mean == pytest.approx(math.pi / 2)


def test_lproj_shape_checks():
    theta, conf, hair = _maps()
    with pytest.raises(ValueError):
        projection_error(theta, theta[:1], conf, hair)
    with pytest.raises(ValueError):
        projection_error(theta, theta, conf, hair, torch.ones(1, 8, 8, dtype=torch.bool))


# --------------------------------------------------------------------------------------------
# L_tan, Angle3D
# --------------------------------------------------------------------------------------------

def test_tangential_zero_and_one():
    o = torch.tensor([[1.0, 0, 0], [0, 2.0, 0], [0, 0, -1.0]])
    n_perp = torch.tensor([[0, 0, 3.0], [1.0, 0, 0], [0, 1.0, 0]])
    assert tangential_error(o, n_perp) == pytest.approx(0.0)
    assert tangential_error(o, -3 * o) == pytest.approx(1.0)
    # 45° gives cos 45°; weights select points
    n45 = torch.tensor([[1.0, 1.0, 0]])
    assert tangential_error(o[:1], n45) == pytest.approx(math.sqrt(0.5))
    mixed_n = torch.cat([n_perp[:2], o[2:]])  # 0, 0, 1
    assert tangential_error(o, mixed_n) == pytest.approx(1 / 3)
    assert tangential_error(o, mixed_n, torch.tensor([True, False, True])) == pytest.approx(0.5)
    assert tangential_error(o, mixed_n, torch.tensor([1.0, 1.0, 2.0])) == pytest.approx(0.5)
    assert math.isnan(tangential_error(o, mixed_n, torch.zeros(3)))


def test_tangential_skips_zero_vectors():
    o = torch.tensor([[1.0, 0, 0], [0, 0, 0]])
    n = torch.tensor([[1.0, 0, 0], [1.0, 0, 0]])
    assert tangential_error(o, n) == pytest.approx(1.0)


def test_angle3d_sign_free():
    g = torch.Generator().manual_seed(0)
    o = torch.nn.functional.normalize(torch.randn(50, 3, generator=g), dim=-1)
    assert angle3d_deg(o, o) == pytest.approx(0.0, abs=1e-6)
    assert angle3d_deg(o, -o) == pytest.approx(0.0, abs=1e-6)
    assert angle3d_deg(o, -2.5 * o) == pytest.approx(0.0, abs=1e-6)
    perp = torch.nn.functional.normalize(torch.linalg.cross(o, torch.randn(50, 3, generator=g)),
                                         dim=-1)
    assert angle3d_deg(o, perp) == pytest.approx(90.0, abs=1e-6)
    deg, ok = angle3d_per_point_deg(torch.tensor([[1.0, 0, 0], [1.0, 0, 0]]),
                                    torch.tensor([[1.0, 1.0, 0], [-1.0, 1.0, 0]]))
    assert ok.all() and torch.allclose(deg, torch.tensor([45.0, 45.0], dtype=torch.float64))
    w = torch.tensor([1.0, 0.0])
    assert angle3d_deg(o[:2], torch.stack([o[0], perp[1]]), w) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError):
        angle3d_deg(o, o[:3])


def test_angle3d_tiny_angles_are_accurate():
    o = torch.tensor([[1.0, 0, 0]])
    eps = 1e-5  # radians; arccos in float32 could not resolve this
    t = torch.tensor([[math.cos(eps), math.sin(eps), 0]])
    assert angle3d_deg(o, t) == pytest.approx(math.degrees(eps), rel=1e-3)


# --------------------------------------------------------------------------------------------
# Chamfer
# --------------------------------------------------------------------------------------------

def test_chamfer_self_and_shift():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, size=(500, 3))
    same = chamfer(pts, pts)
    assert same == {"a_to_b": 0.0, "b_to_a": 0.0, "chamfer": 0.0}
    # A grid shifted by less than half its spacing: every nearest neighbour is the shifted twin.
    ax = np.arange(5) * 0.1
    grid = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    shift = np.array([0.012, -0.016, 0.0])  # |shift| = 0.02 < 0.05
    d = chamfer(torch.from_numpy(grid).float(), grid + shift)
    assert d["a_to_b"] == pytest.approx(0.02, abs=1e-6)
    assert d["b_to_a"] == pytest.approx(0.02, abs=1e-6)
    assert d["chamfer"] == pytest.approx(0.02, abs=1e-6)


def test_chamfer_asymmetric():
    a = np.zeros((1, 3))
    b = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    d = chamfer(a, b)
    assert d["a_to_b"] == 0.0 and d["b_to_a"] == pytest.approx(1.5)
    assert d["chamfer"] == pytest.approx(0.75)
    with pytest.raises(ValueError):
        chamfer(np.zeros((0, 3)), b)
    with pytest.raises(ValueError):
        chamfer(np.zeros((4, 2)), b)


# --------------------------------------------------------------------------------------------
# Figures and table
# --------------------------------------------------------------------------------------------

def test_eval_figures_dict_round_trip():
    f = EvalFigures(iou=0.846, l_proj=0.368, l_tan=float("nan"))
    d = f.to_dict()
    assert d == {"iou": 0.846, "l_proj": 0.368, "l_tan": None, "angle3d": None, "chamfer": None}
    json.dumps(d, allow_nan=False)
    assert EvalFigures.from_dict(d) == EvalFigures(iou=0.846, l_proj=0.368)


def test_markdown_table():
    rows = {
        "NeuralHaircut": EvalFigures(iou=0.815, l_proj=0.391),
        "HairStep": EvalFigures(iou=0.682, l_proj=0.526),
        "PanoHair (ours)": EvalFigures(iou=0.846, l_proj=0.368, l_tan=0.16, angle3d=12.5,
                                       chamfer=0.004),
    }
    table = markdown_table(rows)
    lines = table.strip().split("\n")
    assert len(lines) == 5
    assert lines[0].startswith("| Model | Hair Seg. (IoU)")
    assert "L_proj (rad)" in lines[0] and "Angle3D (°)" in lines[0] and "Chamfer" in lines[0]
    assert lines[2] == "| NeuralHaircut | 0.815 | 0.391 | – | – | – |"
    assert lines[4] == "| PanoHair (ours) | **0.846** | **0.368** | 0.160 | 12.500 | 0.004 |"
    assert all(line.count("|") == lines[0].count("|") for line in lines)
    assert EvalFigures.markdown_table(rows) == table
    # Unmeasured columns are left out.
    only = markdown_table({"a": EvalFigures(iou=0.5), "b": EvalFigures(iou=0.25)})
    assert "L_tan" not in only and "**0.500**" in only
