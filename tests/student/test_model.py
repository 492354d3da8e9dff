import json

import pytest
import torch

from panohair.geometry.cameras import frontal_camera
from panohair.render.rays import camera_rays
from panohair.render.surface import first_sign_change
from panohair.render.volume import render_rays
from panohair.student.model import Student, StudentConfig, StudentOutput


def _trigrid(n=2, c=32, d=3, h=12, w=12, seed=0, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(n, 3, c, d, h, w, generator=g)


def _points(n=2, m=500, lo=-0.75, hi=0.75, seed=1):
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, m, 3, generator=g)


def _sphere(cfg, x):
    c0 = torch.tensor(cfg.sphere_centre, dtype=torch.float32)
    return torch.linalg.vector_norm(x - c0, dim=-1) - cfg.sphere_radius


def test_sdf_at_init_is_exactly_the_sphere_for_random_trigrids():
    torch.manual_seed(0)
    model = Student()
    x = _points()
    for seed in (0, 1):
        out = model(_trigrid(seed=seed, scale=3.0), x)
        assert isinstance(out, StudentOutput)
        assert out.sdf.shape == (2, 500)
        assert torch.equal(out.sdf, _sphere(model.config, x))
        assert torch.equal(model.sdf(_trigrid(seed=seed), x), _sphere(model.config, x))
    # The other heads do depend on the features (the test above is not trivially satisfied).
    a, b = model(_trigrid(seed=0), x), model(_trigrid(seed=1), x)
    assert (a.rgb - b.rgb).abs().max() > 1e-3


def test_output_ranges_and_shapes():
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=32, layers=3))
    out = model(_trigrid(scale=5.0), _points(lo=-0.5, hi=0.5))
    assert out.rgb.shape == (2, 500, 3) and out.orientation.shape == (2, 500, 3)
    assert out.hair_logit.shape == (2, 500)
    assert ((out.rgb >= 0) & (out.rgb <= 1)).all()
    norms = out.orientation.norm(dim=-1)
    torch.testing.assert_close(norms, torch.ones_like(norms), atol=1e-5, rtol=0)
    assert ((out.hair_prob >= 0) & (out.hair_prob <= 1)).all()
    # layers hidden layers: 3 Linear + Softplus pairs.
    assert sum(isinstance(l, torch.nn.Linear) for l in model.mlp) == 3


def test_hair_and_orientation_is_the_forward_pass_attributes():
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=32, layers=2))
    tg, x = _trigrid(scale=5.0), _points(lo=-0.5, hi=0.5)
    out = model(tg, x)
    prob, direction = model.hair_and_orientation(tg, x)
    torch.testing.assert_close(prob, out.hair_prob)
    torch.testing.assert_close(direction, out.orientation)


def test_gradients_reach_trigrid_and_every_parameter():
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=32))
    tg = _trigrid().requires_grad_(True)
    x = _points(lo=-0.45, hi=0.45)
    out = model(tg, x)
    g = torch.Generator().manual_seed(3)
    loss = (
        out.sdf.sum() + out.rgb.sum() + out.hair_logit.sum()
        + (out.orientation * torch.randn(out.orientation.shape, generator=g)).sum()
        + model.density(out.sdf).mean()
    )
    loss.backward()
    assert tg.grad is not None and torch.isfinite(tg.grad).all() and tg.grad.abs().sum() > 0
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    # The SDF residual's zero init is a starting point, not a frozen layer.
    assert model.head_sdf.weight.grad.abs().sum() > 0


def test_sdf_and_normal_at_init_is_the_sphere_normal_also_under_no_grad():
    model = Student()
    tg = _trigrid(n=1)
    x = _points(n=1, m=300)
    c0 = torch.tensor(model.config.sphere_centre)
    expect = torch.nn.functional.normalize(x - c0, dim=-1)
    with torch.no_grad():
        s, grad = model.sdf_and_normal(tg, x)
    assert not s.requires_grad and not grad.requires_grad
    torch.testing.assert_close(s, _sphere(model.config, x))
    torch.testing.assert_close(grad, expect, atol=1e-5, rtol=0)

    # create_graph=True: the gradient is differentiable (eikonal/tangential losses train Ψ).
    s, grad = model.sdf_and_normal(tg, x, create_graph=True)
    assert grad.requires_grad
    ((grad.norm(dim=-1) - 1) ** 2 + grad[..., 0]).sum().backward()
    assert model.head_sdf.weight.grad.abs().sum() > 0

    # create_graph=False with grad enabled: s stays usable for a backward pass.
    model.zero_grad()
    s, grad = model.sdf_and_normal(tg, x)
    assert s.requires_grad and not grad.requires_grad
    s.sum().backward()
    assert model.head_sdf.bias.grad is not None


def test_init_student_renders_a_sphere_through_render_rays():
    model = Student()
    tg = _trigrid(n=1)
    res = 8
    origins, dirs = camera_rays(frontal_camera(1), res)
    with torch.no_grad():
        out = render_rays(model.field(tg), origins, dirs, n_coarse=32, n_fine=32,
                          activation=model.sdf2dens)
    assert out.values["rgb"].shape == (1, res * res, 3)
    assert set(out.values) == {"rgb"}  # rendering runs the geometry trunk only
    opacity = out.opacity.reshape(res, res)
    # Central pixels look through the sphere; corners (≥ 0.36 off axis at the origin) miss it.
    assert (opacity[3:5, 3:5] > 0.99).all()
    assert (opacity[[0, 0, -1, -1], [0, -1, 0, -1]] < 1e-3).all()
    rgb = out.values["rgb"][0]
    assert ((rgb >= 0) & (rgb <= 1.0 + 1e-6)).all()
    # The first sign change of the rendered SDF samples lies on the analytic sphere.
    t_hit, hit = first_sign_change(out.raw, out.t_samples)
    assert hit.reshape(res, res)[3:5, 3:5].all()
    pts = origins + t_hit[..., None] * dirs
    s_true = _sphere(model.config, pts)[hit]
    assert s_true.abs().max() < 2e-3


def test_config_round_trip_through_json():
    cfg = StudentConfig(feature_dim=8, hidden=16, layers=1, sphere_centre=(0.1, 0.0, 0.0),
                        sphere_radius=0.3, beta_init=0.02)
    model = Student(cfg)
    d = json.loads(json.dumps(model.config_dict()))
    assert d["sphere_centre"] == [0.1, 0.0, 0.0]
    clone = Student.from_config_dict(d)
    assert clone.config == cfg
    clone.load_state_dict(model.state_dict())
    tg, x = _trigrid(n=1, c=8), _points(n=1, m=50)
    a, b = model(tg, x), clone(tg, x)
    for f in ("sdf", "rgb", "hair_logit", "orientation"):
        assert torch.equal(getattr(a, f), getattr(b, f))
    torch.testing.assert_close(clone.beta, torch.tensor(0.02))
    with pytest.raises(ValueError):
        Student.from_config_dict({**d, "bogus": 1})


def test_rejects_mismatched_feature_dim():
    model = Student(StudentConfig(feature_dim=16))
    with pytest.raises(ValueError):
        model(_trigrid(n=1, c=32), _points(n=1, m=4))


def test_attribute_losses_do_not_reach_the_geometry_trunk():
    # Labels and orientations have their own trunk: their gradients leave the SDF untouched.
    model = Student()
    tg = _trigrid(n=1)
    x = torch.rand(1, 64, 3) * 0.4 - 0.2
    out = model(tg, x)
    (out.hair_logit.sum() + out.orientation.sum()).backward()
    assert all(p.grad is None for p in model.mlp.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.mlp_attributes.parameters())


def test_mixture_readout_starts_as_the_sphere_and_trains_every_part():
    # sdf_experts = K: a softmax gate over the trunk mixes K linear readouts of the features.
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=32, sdf_experts=4))
    assert not hasattr(model, "head_sdf")
    x = _points(lo=-0.45, hi=0.45)
    tg = _trigrid(scale=3.0).requires_grad_(True)
    assert torch.equal(model.sdf(tg, x), _sphere(model.config, x))
    s, grad = model.sdf_and_normal(tg, x, create_graph=True)
    ((grad.norm(dim=-1) - 1) ** 2).sum().backward(retain_graph=True)
    # At init the gate's gradient is zero (every readout is zero), the readouts' is not.
    assert model.sdf_readouts.weight.grad.abs().sum() > 0
    model.zero_grad()
    with torch.no_grad():
        model.sdf_readouts.weight.normal_(0, 0.1)
    model.sdf(tg, x).sum().backward()
    for p in model.sdf_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0
    assert tg.grad.abs().sum() > 0
    ids = {id(p) for p in model.sdf_parameters()}
    assert ids.isdisjoint(map(id, model.attribute_parameters()))
    assert ids.isdisjoint(map(id, model.appearance_parameters()))
    assert id(model.head_rgb.weight) not in ids and id(model.head_rgb.weight) in set(map(id, model.appearance_parameters()))


def test_mixture_readout_selects_a_feature_channel_exactly():
    # The reason for the mixture: with one gate saturated, s is that readout exactly, so a
    # readout of one feature channel gives that channel's value to the features' own precision.
    model = Student(StudentConfig(feature_dim=8, hidden=16, sdf_experts=2))
    tg, x = _trigrid(n=1, c=8), _points(n=1, m=200, lo=-0.45, hi=0.45)
    with torch.no_grad():
        for m in (model.sdf_gate, model.sdf_readouts):
            m.weight.zero_(); m.bias.zero_()
        model.sdf_gate.bias[1] = 60.0
        model.sdf_readouts.weight[1, 3] = 1.0  # channel 3
        model.sdf_readouts.weight[1, 8] = -1.0  # cancels the sphere term
    f = model._features(tg, x)
    torch.testing.assert_close(model.sdf(tg, x), f[..., 3], atol=1e-5, rtol=0)


def test_mixture_readout_config_round_trip_and_bad_count():
    model = Student(StudentConfig(feature_dim=8, hidden=16, sdf_experts=3))
    clone = Student.from_config_dict(json.loads(json.dumps(model.config_dict())))
    clone.load_state_dict(model.state_dict())
    assert clone.config.sdf_experts == 3
    with pytest.raises(ValueError, match="sdf_experts"):
        StudentConfig(sdf_experts=-1)
    # A checkpoint of the plain readout does not load into the mixture (different tensors).
    with pytest.raises(RuntimeError):
        clone.load_state_dict(Student(StudentConfig(feature_dim=8, hidden=16)).state_dict())


def test_tangent_orientation_lies_in_the_sdf_tangent_plane():
    """With tangent_orientation every output orientation is ⟂ ∇s (L_tan exactly 0); a given normal
    is used as it is; without the flag the head's vector is returned unchanged."""
    torch.manual_seed(0)
    free = Student(StudentConfig(hidden=32))
    with torch.no_grad():  # a non-sphere SDF, so that ∇s varies with the features
        free.head_sdf.weight.normal_(0, 0.5)
    tangent = Student(StudentConfig(hidden=32, tangent_orientation=True))
    tangent.load_state_dict(free.state_dict())
    tg, x = _trigrid(scale=3.0), _points(lo=-0.4, hi=0.4)
    _, grad = free.sdf_and_normal(tg, x)
    n = torch.nn.functional.normalize(grad, dim=-1)
    raw = free(tg, x).orientation
    for o in (tangent(tg, x).orientation, tangent.hair_and_orientation(tg, x)[1]):
        assert (o * n).sum(-1).abs().max() < 1e-5
        torch.testing.assert_close(o.norm(dim=-1), torch.ones(2, 500), atol=1e-5, rtol=0)
        expected = torch.nn.functional.normalize(raw - (raw * n).sum(-1, keepdim=True) * n, dim=-1)
        torch.testing.assert_close(o, expected, atol=1e-5, rtol=0)
    assert (raw * n).sum(-1).abs().mean() > 0.1  # the free head is not tangent (the test can fail)
    # a normal given by the caller (any length) replaces ∇s
    axis = torch.tensor([0.0, 0.0, 2.0]).expand(2, 500, 3)
    _, o = tangent.hair_and_orientation(tg, x, normal=axis)
    assert o[..., 2].abs().max() < 1e-6
    torch.testing.assert_close(free.hair_and_orientation(tg, x, normal=axis)[1], raw)
    with pytest.raises(ValueError, match="normal must be"):
        tangent.hair_and_orientation(tg, x, normal=axis[:, :10])
    # the orientation losses reach the attribute trunk through the projection, not the geometry
    tangent.zero_grad()
    tangent.hair_and_orientation(tg, x)[1][..., 0].sum().backward()
    assert tangent.head_orient.weight.grad.abs().sum() > 0
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in tangent.sdf_parameters())


def test_tangent_orientation_config_round_trip_and_old_checkpoints():
    cfg = StudentConfig(tangent_orientation=True)
    assert StudentConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    old = StudentConfig().to_dict()
    del old["tangent_orientation"]  # a checkpoint written before the option existed
    assert StudentConfig.from_dict(old).tangent_orientation is False
