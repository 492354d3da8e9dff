"""The PanoHead generator's structure and modules against the reference facts (§1–§11)."""

from __future__ import annotations

import copy
import math

import pytest
import torch
import torch.nn.functional as F
from _panohead_helpers import small_generator, small_init_kwargs

from panohair.geometry.cameras import camera_vector, frontal_camera, yaw_pitch_pose
from panohair.render.rays import camera_rays
from panohair.render.volume import march as foundation_march
from panohair.student.trigrid import backbone_to_trigrid, sample_trigrid
from panohair.teachers.panohead.decoder import OSGDecoder
from panohair.teachers.panohead.generator import RELEASE_INIT_KWARGS, PanoHeadGenerator
from panohair.teachers.panohead.networks import (
    SynthesisBlock,
    SynthesisLayer,
    ToRGBLayer,
    block_ws_ranges,
)
from panohair.teachers.panohead.ops import fir_filter
from panohair.teachers.panohead.renderer import (
    CROP_SIGMA,
    RenderOptions,
    box_crop,
    march,
    render_trigrid,
    sample_pdf,
    sample_rays,
    stratified_depths,
)


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def full():
    return PanoHeadGenerator(**RELEASE_INIT_KWARGS)


@pytest.fixture(scope="module")
def small():
    return small_generator(0)


# --------------------------------------------------------------------------------------------
# Structure (full size, not run)
# --------------------------------------------------------------------------------------------

REFERENCE_SHAPES = {  # reference §2
    "backbone.mapping.embed.weight": (512, 25),
    "backbone.mapping.fc0.weight": (512, 1024),
    "backbone.mapping.fc1.weight": (512, 512),
    "backbone.mapping.w_avg": (512,),
    "backbone.synthesis.b4.const": (512, 4, 4),
    "backbone.synthesis.b256.torgb.weight": (288, 128, 1, 1),
    "decoder.net.0.weight": (64, 32),
    "decoder.net.2.weight": (33, 64),
    "torgb.weight": (3, 32, 1, 1),
    "torgb.affine.weight": (32, 512),
    "t_mapping.embed.weight": (3, 25),
    "t_mapping.fc0.weight": (3, 515),
    "t_mapping.fc1.weight": (3, 3),
    "t_mapping.w_avg": (3,),
    "superresolution.block1.torgb.weight": (3, 128, 1, 1),
}


def test_full_size_state_dict_is_the_official_inventory(full):
    sd = full.state_dict()
    assert len(sd) == 295
    for key, shape in REFERENCE_SHAPES.items():
        assert tuple(sd[key].shape) == shape, key
    prefixes = ("backbone.mapping.", "backbone.synthesis.b", "decoder.net.0.", "decoder.net.2.",
                "torgb.", "t_mapping.", "bcg_synthesis.b", "superresolution.block0.",
                "superresolution.block1.")
    assert all(k.startswith(prefixes) for k in sd)
    # "About 54.6 M parameters plus buffers, of which the backbone is about 29.8 M."
    total = sum(t.numel() for t in sd.values())
    backbone = sum(t.numel() for k, t in sd.items() if k.startswith("backbone."))
    assert abs(total - 54.6e6) < 0.05e6 and abs(backbone - 29.8e6) < 0.1e6
    assert all(t.dtype == torch.float32 for t in sd.values())
    filters = [k for k in sd if k.endswith("resample_filter")]
    assert filters and all(torch.equal(sd[k], fir_filter()) for k in filters)


def test_full_size_channels_noise_and_ws(full):
    syn = full.backbone.synthesis
    assert syn.block_resolutions == [4, 8, 16, 32, 64, 128, 256]
    assert [b.out_channels for b in syn.blocks] == [512, 512, 512, 512, 512, 256, 128]
    assert all(b.torgb.out_channels == 288 for b in syn.blocks)  # 3 planes × 32 × D = 3
    assert syn.num_ws == full.num_ws == 14 and full.backbone.mapping.num_ws == 14
    assert block_ws_ranges(syn.blocks) == [(0, 2), (1, 4), (3, 6), (5, 8), (7, 10), (9, 12), (11, 14)]
    bcg = full.bcg_synthesis
    assert bcg.num_ws == 12 and bcg.img_channels == 32
    assert [b.out_channels for b in bcg.blocks] == [512, 512, 512, 512, 256, 128]
    sd = full.state_dict()
    assert sd["backbone.synthesis.b4.conv1.noise_const"].shape == (4, 4)
    for r in (8, 16, 32, 64, 128, 256):
        for conv in ("conv0", "conv1"):
            assert sd[f"backbone.synthesis.b{r}.{conv}.noise_const"].shape == (r, r)
            assert sd[f"backbone.synthesis.b{r}.{conv}.noise_strength"].shape == ()
    assert sd["superresolution.block0.conv0.noise_const"].shape == (256, 256)
    assert sd["superresolution.block1.conv1.noise_const"].shape == (512, 512)
    sr = full.superresolution
    assert (sr.block0.in_channels, sr.block0.out_channels, sr.block1.out_channels) == (32, 256, 128)


def test_full_size_clamps_precision_and_gains(full):
    def layers(mod):
        return [m for m in mod.modules() if isinstance(m, (SynthesisLayer, ToRGBLayer))]

    # Backbone and background: fp32, unclamped; SR: fp16 blocks (on CUDA) clamped at ±256.
    for part in (full.backbone, full.bcg_synthesis):
        assert all(m.conv_clamp is None for m in layers(part))
        assert not any(b.use_fp16 for b in part.modules() if isinstance(b, SynthesisBlock))
    assert all(m.conv_clamp == 256 for m in layers(full.superresolution))
    assert full.superresolution.block0.use_fp16 and full.superresolution.block1.use_fp16
    assert full.torgb.conv_clamp is None
    m = full.backbone.mapping
    assert m.embed.weight_gain == pytest.approx(1 / 5) and m.embed.lr_multiplier == 1
    assert m.fc0.weight_gain == pytest.approx(0.01 / 32) and m.fc0.bias_gain == 0.01
    assert m.fc1.weight_gain == pytest.approx(0.01 / math.sqrt(512))
    assert (m.fc0.activation, m.fc1.activation) == ("lrelu", "lrelu")
    t = full.t_mapping
    assert t.embed.weight_gain == pytest.approx(1 / 5)
    assert t.fc0.weight_gain == pytest.approx(1 / math.sqrt(515)) and t.fc0.activation == "lrelu"
    assert t.fc1.weight_gain == pytest.approx(1 / math.sqrt(3)) and t.fc1.activation == "linear"
    d = full.decoder.net
    assert d[0].weight_gain == pytest.approx(1 / math.sqrt(32)) and d[2].weight_gain == pytest.approx(1 / 8)
    assert isinstance(d[1], torch.nn.Softplus) and d[1].beta == 1
    assert not full.training  # like G_ema


def test_unknown_options_are_refused():
    with pytest.raises(ValueError, match="bogus"):
        PanoHeadGenerator(**small_init_kwargs(), bogus=1)
    kw = small_init_kwargs()
    kw["mapping_kwargs"] = {"num_layers": 2, "whatever": 3}
    with pytest.raises(ValueError, match="whatever"):
        PanoHeadGenerator(**kw)


# --------------------------------------------------------------------------------------------
# Mapping, truncation, conditioning, ws slicing, camera offset
# --------------------------------------------------------------------------------------------

def _norm2(v):
    return v * (v.square().mean(1, keepdim=True) + 1e-8).rsqrt()


def test_mapping_follows_the_reference_formulas(small):
    m = small.backbone.mapping
    z = torch.randn(3, 512, generator=_gen(1))
    c = frontal_camera(3)
    lrelu = lambda v: F.leaky_relu(v, 0.2) * math.sqrt(2)
    x = _norm2(z)
    y = _norm2(c @ (m.embed.weight / 5).T + m.embed.bias)
    h = lrelu(torch.cat([x, y], 1) @ (m.fc0.weight * 0.01 / 32).T + 0.01 * m.fc0.bias)
    w = lrelu(h @ (m.fc1.weight * 0.01 / math.sqrt(512)).T + 0.01 * m.fc1.bias)
    with torch.no_grad():
        ws = small.mapping(z, c)
        assert ws.shape == (3, small.num_ws, 512)
        assert torch.allclose(ws, w[:, None].expand_as(ws), atol=1e-5, rtol=1e-5)
        trunc = small.mapping(z, c, truncation_psi=0.7, truncation_cutoff=4)
        w_avg = m.w_avg
        assert torch.allclose(trunc[:, :4], w_avg + 0.7 * (ws[:, :4] - w_avg), atol=1e-5)
        assert torch.equal(trunc[:, 4:], ws[:, 4:])
        all_layers = small.mapping(z, c, truncation_psi=0.0)
        assert torch.allclose(all_layers, w_avg.expand_as(ws))


def test_conditioning_scale_and_zeroing():
    z = torch.randn(2, 512, generator=_gen(2))
    c1 = frontal_camera(2)
    c2 = camera_vector(yaw_pitch_pose(torch.tensor([0.8, -1.0]), torch.tensor([0.1, 0.2])))
    g = small_generator(0)
    with torch.no_grad():
        assert not torch.equal(g.mapping(z, c1), g.mapping(z, c2))
        for change in ({"c_gen_conditioning_zero": True}, {"c_scale": None}):
            kw = small_init_kwargs()
            kw["rendering_kwargs"].update(change)
            if change.get("c_scale", 1) is None:
                del kw["rendering_kwargs"]["c_scale"]  # a missing c_scale means 0 (pitfall 11)
            g2 = PanoHeadGenerator(**kw, neural_rendering_resolution=16)
            g2.load_state_dict(g.state_dict())
            assert torch.equal(g2.mapping(z, c1), g2.mapping(z, c2))


def test_each_block_consumes_its_ws_slice(small):
    calls = []
    hooks = []
    for name, mod in small.backbone.synthesis.named_modules():
        if isinstance(mod, (SynthesisLayer, ToRGBLayer)):
            hooks.append(mod.affine.register_forward_hook(
                lambda m, inp, out, name=name: calls.append((name, int(inp[0][0, 0].round())))))
    try:
        k = small.num_ws
        ws = torch.arange(k, dtype=torch.float32)[None, :, None].expand(1, k, 512).contiguous()
        with torch.no_grad():
            small.planes(ws)
    finally:
        for h in hooks:
            h.remove()
    got = dict(calls)
    assert got["b4.conv1"] == 0 and got["b4.torgb"] == 1
    idx = 1
    for r in small.backbone.synthesis.block_resolutions[1:]:
        assert (got[f"b{r}.conv0"], got[f"b{r}.conv1"], got[f"b{r}.torgb"]) == (idx, idx + 1, idx + 2)
        idx += 2
    assert idx + 1 == k


def test_camera_offset_is_added_to_the_translation_by_forward_only(small):
    z = torch.randn(1, 512, generator=_gen(3))
    c = frontal_camera(1)
    with torch.no_grad():
        delta = small.delta_c(z, c)
        assert delta.shape == (1, 3) and bool((delta != 0).all())
        moved = small.offset_cameras(c, delta)
        changed = (moved != c).nonzero()[:, 1].tolist()
        assert changed == [3, 7, 11]
        assert torch.equal(moved[0, [3, 7, 11]], c[0, [3, 7, 11]] + delta[0])
        out = small(z, c, generator=_gen(4))
        ref = small.synthesis(small.mapping(z, c), moved, generator=_gen(4))
        plain = small.synthesis(small.mapping(z, c), c, generator=_gen(4))
    assert torch.equal(out["image_raw"], ref["image_raw"])
    assert not torch.equal(out["image_raw"], plain["image_raw"])


# --------------------------------------------------------------------------------------------
# Tri-grid layout and plane order
# --------------------------------------------------------------------------------------------

def test_backbone_channel_layout():
    planes = torch.arange(288, dtype=torch.float32)[None, :, None, None].expand(1, 288, 2, 2)
    tg = backbone_to_trigrid(planes)
    for p, c, d in [(0, 0, 0), (1, 5, 2), (2, 31, 1)]:
        assert float(tg[0, p, c, d, 0, 0]) == 96 * p + 3 * c + d


@pytest.mark.parametrize("plane, depth_axis", [(0, 2), (1, 1), (2, 0)])
def test_plane_order_is_panoheads(plane, depth_axis):
    # A plane that is 1 everywhere reaches 2/3 along its depth axis but only 0.5 in-plane:
    # XY (depth z), XZ (depth y), YZ (depth x). EG3D's third plane would be (z, x; depth y).
    tg = torch.zeros(1, 3, 32, 3, 8, 8)
    tg[0, plane] = 1.0
    for axis in range(3):
        p = torch.zeros(1, 1, 3)
        p[0, 0, axis] = 0.6
        f = sample_trigrid(tg, p)[0, 0, 0]
        if axis == depth_axis:
            assert 0 < float(f) < 1 / 3
        else:
            assert float(f) == 0.0
    assert float(sample_trigrid(tg, torch.zeros(1, 1, 3))[0, 0, 0]) == pytest.approx(1 / 3)


def test_point_query_is_decoder_of_mean_feature_without_crop(small):
    z = torch.randn(1, 512, generator=_gen(5))
    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.45, 0.0, 0.0], [0.0, 0.7, 0.0], [0.0, 0.0, 0.3]]])
    with torch.no_grad():
        ws = small.mapping(z, frontal_camera(1))
        tg = small.trigrid(ws)
        out = small.query(tg, pts)
        ref = small.decoder(sample_trigrid(tg, pts))
        mixed = small.sample_mixed(pts, None, ws)
    assert out["sigma"].shape == (1, 4, 1) and out["rgb"].shape == (1, 4, 32)
    assert torch.equal(out["sigma"], ref["sigma"]) and torch.equal(mixed["rgb"], out["rgb"])
    assert bool((out["sigma"] != CROP_SIGMA).all())  # no box crop in point queries


def test_decoder_activations():
    x = torch.randn(1, 50, 32, generator=_gen(6))
    torch.manual_seed(0)
    none = OSGDecoder(activation="none")
    sig = OSGDecoder(activation="sigmoid")
    sig.load_state_dict(none.state_dict())
    a, b = none(x), sig(x)
    assert torch.equal(a["sigma"], b["sigma"])
    assert torch.allclose(b["rgb"], torch.sigmoid(a["rgb"]) * 1.002 - 0.001)
    assert float(a["rgb"].detach().abs().max()) > 1.01  # linear features are not squashed


# --------------------------------------------------------------------------------------------
# Rays and rendering
# --------------------------------------------------------------------------------------------

def test_rays_agree_with_the_foundations_camera_rays():
    c = camera_vector(yaw_pitch_pose(torch.tensor([0.0, 1.2]), torch.tensor([0.0, -0.3])))
    o, d = sample_rays(c[:, :16].view(-1, 4, 4), c[:, 16:].view(-1, 3, 3), 16)
    o2, d2 = camera_rays(c, 16)
    assert o.shape == (2, 256, 3) and torch.allclose(o, o2)
    assert torch.allclose(d, d2, atol=1e-6)
    assert torch.allclose(d.norm(dim=-1), torch.ones(2, 256))


def test_coarse_depths_are_jittered_linspace():
    opts = RenderOptions()
    assert (opts.depth_resolution, opts.depth_resolution_importance, opts.ray_start, opts.ray_end) == (48, 48, 2.25, 3.3)
    u = torch.rand(1, 5, 48, 1, generator=_gen(7))
    t = stratified_depths(1, 5, opts, "cpu", u)
    delta = 1.05 / 47
    base = torch.linspace(2.25, 3.3, 48).reshape(1, 1, 48, 1)
    assert torch.allclose(t, base + u * delta)
    assert float(t.min()) >= 2.25 and float(t.max()) < 3.3 + delta + 1e-6
    assert delta == pytest.approx(0.02234, abs=1e-5)


def test_box_crop_limits_x_and_z_only():
    coords = torch.tensor([[[0.39, 0.0, 0.0], [0.41, 0.0, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, -0.45]]])
    sigma = torch.full((1, 4, 1), 3.0)
    out = box_crop(sigma, coords, RenderOptions())[0, :, 0].tolist()
    assert out == [3.0, CROP_SIGMA, 3.0, CROP_SIGMA]


def test_marcher_softplus_and_foundation_agreement():
    t = torch.sort(2.25 + 1.05 * torch.rand(2, 3, 20, 1, generator=_gen(8)), dim=2).values
    sigma = 5 * torch.randn(2, 3, 20, 1, generator=_gen(9))
    colors = torch.randn(2, 3, 20, 4, generator=_gen(10))
    rgb, depth, w = march(colors, sigma, t)
    ref = foundation_march(sigma[..., 0], t[..., 0], colors, activation=lambda s: F.softplus(s - 1))
    assert torch.allclose(rgb, ref["values"], atol=1e-5)
    assert torch.allclose(w[..., 0], ref["weights"], atol=1e-6)
    assert torch.allclose(depth[..., 0], ref["depth"], atol=1e-4)
    empty = march(colors, torch.full_like(sigma, CROP_SIGMA), t)
    assert torch.isinf(empty[1]).all() and float(empty[2].abs().max()) == 0.0


def test_importance_pdf_follows_the_weights():
    bins = torch.linspace(0, 1, 11).expand(4, 11)
    weights = torch.zeros(4, 10)
    weights[:, 6] = 1.0
    u = torch.rand(4, 64, generator=_gen(11))
    s = sample_pdf(bins, weights, u)
    inside = ((s >= 0.6) & (s <= 0.7)).float().mean()
    assert float(inside) > 0.99


def _sphere_model(radius=0.3, k=3000.0):
    calls = []

    def model(coords):
        calls.append(coords.shape[1])
        sigma = k * (radius - coords.norm(dim=-1, keepdim=True))
        return {"sigma": sigma, "rgb": coords}

    return model, calls


def test_render_uses_48_plus_48_samples_and_finds_a_sphere():
    model, calls = _sphere_model()
    c = frontal_camera(1)
    o, d = sample_rays(c[:, :16].view(-1, 4, 4), c[:, 16:].view(-1, 3, 3), 8)
    feats, depth, w = render_trigrid(model, o, d, RenderOptions(), generator=_gen(12))
    assert calls == [64 * 48, 64 * 48]
    centre = depth[0, 3 * 8 + 3, 0]  # a ray close to the axis
    assert abs(float(centre) - 2.4) < 0.03 and float(w[0, 3 * 8 + 3, 0]) > 0.99
    # chunking changes nothing
    model2, calls2 = _sphere_model()
    feats2, depth2, w2 = render_trigrid(model2, o, d, RenderOptions(), generator=_gen(12), chunk=10)
    assert torch.equal(feats, feats2) and torch.equal(depth, depth2) and torch.equal(w, w2)
    assert len(calls2) == 14


def test_render_crops_density_outside_the_box():
    # Dense everywhere, but only |x|, |z| ≤ 0.4 counts: a ray along −x enters at x = 0.4.
    def dense(coords):
        return {"sigma": torch.full_like(coords[..., :1], 1000.0), "rgb": coords}

    cam = camera_vector(yaw_pitch_pose(torch.tensor([math.pi / 2]), torch.tensor([0.0])))
    o, d = sample_rays(cam[:, :16].view(-1, 4, 4), cam[:, 16:].view(-1, 3, 3), 4)
    _, depth, w = render_trigrid(dense, o, d, RenderOptions(), generator=_gen(13))
    assert float(o[0, 0, 0]) == pytest.approx(2.7, abs=1e-5)
    assert bool((depth > 2.3 - 1e-3).all()) and bool((depth < 2.33).all())
    assert bool((w > 0.99).all())


def test_empty_rays_get_the_batch_far_depth():
    def empty(coords):
        return {"sigma": torch.full_like(coords[..., :1], -50.0), "rgb": coords}

    c = frontal_camera(1)
    o, d = sample_rays(c[:, :16].view(-1, 4, 4), c[:, 16:].view(-1, 3, 3), 2)
    _, depth, w = render_trigrid(empty, o, d, RenderOptions(), generator=_gen(14))
    assert float(w.max()) < 1e-10
    assert float(depth.min()) > 3.3 and float(depth.max()) < 3.3 + 1.05 / 47 + 1e-5


def test_synthesis_outputs_shapes_and_ranges(small):
    z = torch.randn(2, 512, generator=_gen(15))
    c = camera_vector(yaw_pitch_pose(torch.tensor([0.0, 2.0]), torch.tensor([0.0, -0.2])))
    with torch.no_grad():
        ws = small.mapping(z, c, 0.7, 14)
        out = small.synthesis(ws, c, generator=_gen(16))
        again = small.synthesis(ws, c, generator=_gen(16))
        other = small.synthesis(ws, c, noise_mode="none", generator=_gen(16))
    r = small.neural_rendering_resolution
    assert out["image"].shape == (2, 3, 512, 512)
    assert out["image_raw"].shape == (2, 3, r, r)
    assert out["image_depth"].shape == (2, 1, r, r) and out["features"].shape == (2, 32, r, r)
    assert float(out["image_depth"].min()) >= 2.25 and float(out["image_depth"].max()) <= 3.3 + 1.05 / 11
    w = out["weights"]
    assert float(w.min()) >= 0 and float(w.max()) <= 1
    assert torch.allclose(out["image_mask"], w * 1.002 - 0.001)
    assert all(torch.isfinite(v).all() for v in out.values())
    assert all(torch.equal(out[k], again[k]) for k in out)  # const noise + seeded draws
    assert not torch.equal(out["image"], other["image"])
    assert small.trigrid(ws).shape == (2, 3, 32, 3, 64, 64)


def test_trigrid_resolution_and_depth_options():
    g = PanoHeadGenerator(**{**small_init_kwargs(), "triplane_size": 32}, triplane_depth=1)
    assert g.backbone.synthesis.b32.torgb.out_channels == 96  # D = 1 ablation: 96 channels
    with torch.no_grad():
        tg = g.trigrid(g.mapping(torch.randn(1, 512), frontal_camera(1)))
    assert tg.shape == (1, 3, 32, 1, 32, 32)
    with pytest.raises(ValueError):
        kw = copy.deepcopy(small_init_kwargs())
        kw["rendering_kwargs"]["superresolution_module"] = "training.superresolution.SuperresolutionHybrid4X"
        PanoHeadGenerator(**kw)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu(small, monkeypatch):
    # TF32 convolutions (cuDNN's default on recent GPUs) would dominate the difference.
    monkeypatch.setattr(torch.backends.cudnn, "allow_tf32", False)
    monkeypatch.setattr(torch.backends.cuda.matmul, "allow_tf32", False)
    z = torch.randn(1, 512, generator=_gen(17))
    c = frontal_camera(1)
    with torch.no_grad():
        ref = small.synthesis(small.mapping(z, c), c, generator=_gen(18), force_fp32=True)
        g = copy.deepcopy(small).cuda()
        ws = g.mapping(z.cuda(), c.cuda())
        f32 = g.synthesis(ws, c.cuda(), generator=_gen(18), force_fp32=True)
        f16 = g.synthesis(ws, c.cuda(), generator=_gen(18))  # SR blocks in fp16, as PanoHead on CUDA
    for k in ("image_raw", "image_depth", "weights", "image"):
        scale = float(ref[k].abs().max())
        assert float((f32[k].cpu() - ref[k]).abs().max()) < 1e-3 * scale, k
    assert f16["image"].dtype == torch.float32
    scale = float(ref["image"].abs().max())
    assert float((f16["image"].cpu() - ref["image"]).abs().max()) < 0.05 * scale
