"""PanoHead operators against the reference facts (reference/panohead.md §3), each checked by
an independent construction rather than by re-running the same code."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from panohair.teachers.panohead.networks import (
    FullyConnectedLayer,
    SynthesisLayer,
    ToRGBLayer,
)
from panohair.teachers.panohead.ops import (
    bias_act,
    conv2d_resample,
    fir_filter,
    modulated_conv2d,
    normalize_2nd_moment,
    upfirdn2d,
    upsample2d,
)


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def test_fir_filter_taps():
    a = np.array([1.0, 3.0, 3.0, 1.0])
    expected = np.outer(a, a) / 64.0
    f = fir_filter()
    assert f.shape == (4, 4) and f.dtype == torch.float32
    assert np.array_equal(f.numpy(), expected.astype(np.float32))
    assert float(f.sum()) == 1.0


def test_skip_upsampling_is_half_pixel_bilinear_inside():
    # 1-D: zero insertion, padding 2/1 and taps 2·(1,3,3,1)/8 give out[2m] = ¼s[m−1] + ¾s[m] and
    # out[2m+1] = ¾s[m] + ¼s[m+1]: bilinear ×2 with half-pixel centres (zero padding at borders).
    x = torch.randn(2, 3, 7, 9, generator=_gen())
    up = upsample2d(x, fir_filter())
    assert up.shape == (2, 3, 14, 18)
    ref = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
    assert torch.allclose(up[..., 1:-1, 1:-1], ref[..., 1:-1, 1:-1], atol=1e-6)
    # At the border the zero padding shows: a constant image loses a quarter at the edge rows.
    ones = upsample2d(torch.ones(1, 1, 4, 4), fir_filter())
    assert torch.allclose(ones[0, 0, 2, 0], torch.tensor(0.75))
    assert torch.allclose(ones[0, 0, 1:-1, 1:-1], torch.ones(6, 6))


def _naive_up_conv(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The reference's words, in loops: transposed convolution stride 2, no padding, weight
    (O, I, 3, 3) with axes swapped and no flip (size 2H + 1); then correlation with 4·k after
    zero padding 1 on every side (size 2H)."""
    c_in, h, wd = x.shape
    c_out = w.shape[0]
    y = np.zeros((c_out, 2 * h + 1, 2 * wd + 1))
    for o in range(c_out):
        for c in range(c_in):
            for i in range(h):
                for j in range(wd):
                    y[o, 2 * i: 2 * i + 3, 2 * j: 2 * j + 3] += x[c, i, j] * w[o, c]
    k = 4 * np.outer([1, 3, 3, 1], [1, 3, 3, 1]) / 64.0
    yp = np.pad(y, ((0, 0), (1, 1), (1, 1)))
    out = np.zeros((c_out, 2 * h, 2 * wd))
    for o in range(c_out):
        for r in range(2 * h):
            for s in range(2 * wd):
                out[o, r, s] = (yp[o, r: r + 4, s: s + 4] * k[::-1, ::-1]).sum()
    return out


def test_upsampling_convolution_matches_the_reference_description():
    x = torch.randn(1, 2, 3, 4, generator=_gen(1))
    w = torch.randn(3, 2, 3, 3, generator=_gen(2))
    got = conv2d_resample(x, w, fir_filter(), up=2, padding=1, flip_weight=False)
    assert got.shape == (1, 3, 6, 8)
    ref = _naive_up_conv(x[0].double().numpy(), w.double().numpy())
    assert np.allclose(got[0].numpy(), ref, atol=1e-5)


def test_grouped_upsampling_equals_per_sample():
    x = torch.randn(2, 3, 4, 4, generator=_gen(3))
    w = torch.randn(2 * 5, 3, 3, 3, generator=_gen(4))
    grouped = conv2d_resample(x.reshape(1, 6, 4, 4), w, fir_filter(), up=2, padding=1, groups=2,
                              flip_weight=False).reshape(2, 5, 8, 8)
    for b in range(2):
        single = conv2d_resample(x[b:b + 1], w[5 * b: 5 * b + 5], fir_filter(), up=2, padding=1,
                                 flip_weight=False)
        assert torch.allclose(grouped[b:b + 1], single, atol=1e-5)


@pytest.mark.parametrize("up", [1, 2])
def test_modulated_conv_demodulates_per_sample(up):
    x = torch.randn(2, 4, 5, 5, generator=_gen(5))
    weight = torch.randn(3, 4, 3, 3, generator=_gen(6))
    styles = torch.randn(2, 4, generator=_gen(7))
    fused = modulated_conv2d(x, weight, styles, up=up, padding=1, resample_filter=fir_filter(),
                             flip_weight=up == 1, fused_modconv=True)
    unfused = modulated_conv2d(x, weight, styles, up=up, padding=1, resample_filter=fir_filter(),
                               flip_weight=up == 1, fused_modconv=False)
    assert torch.allclose(fused, unfused, atol=1e-5)
    for b in range(2):
        w1 = weight * styles[b].reshape(1, -1, 1, 1)
        d = (w1.square().sum(dim=[1, 2, 3]) + 1e-8).rsqrt()
        w2 = w1 * d.reshape(-1, 1, 1, 1)
        ref = conv2d_resample(x[b:b + 1], w2, fir_filter(), up=up, padding=1, flip_weight=up == 1)
        assert torch.allclose(fused[b:b + 1], ref, atol=1e-5)
    # Demodulation makes the layer independent of the weight's scale (no separate weight gain).
    scaled = modulated_conv2d(x, 7.0 * weight, styles, up=up, padding=1, resample_filter=fir_filter(),
                              flip_weight=up == 1)
    assert torch.allclose(scaled, fused, atol=1e-5)


def test_bias_act_order_and_clamp():
    x = torch.tensor([[-1.0, 0.5, 300.0]])
    y = bias_act(x, torch.zeros(3), act="lrelu", clamp=256)
    s = math.sqrt(2)
    assert torch.allclose(y, torch.tensor([[-0.2 * s, 0.5 * s, 256.0]]))
    assert torch.equal(bias_act(x, act="linear"), x)  # no gain, no clamp
    assert float(bias_act(x, act="lrelu").max()) == pytest.approx(300 * s)


def test_normalize_2nd_moment():
    v = 5 * torch.randn(3, 512, generator=_gen(8))
    assert torch.allclose(normalize_2nd_moment(v).square().mean(1), torch.ones(3), atol=1e-5)


@pytest.mark.parametrize("fan_in, lr_mul, act", [(1024, 0.01, "lrelu"), (25, 1.0, "linear"), (515, 1.0, "lrelu")])
def test_fully_connected_runtime_weight_scaling(fan_in, lr_mul, act):
    fc = FullyConnectedLayer(fan_in, 7, activation=act, lr_multiplier=lr_mul)
    with torch.no_grad():
        fc.bias.copy_(torch.randn(7, generator=_gen(9)))
    assert fc.weight_gain == pytest.approx(lr_mul / math.sqrt(fan_in), rel=1e-15)
    assert fc.bias_gain == lr_mul
    x = torch.randn(4, fan_in, generator=_gen(10))
    y = x.double() @ (fc.weight.double() * lr_mul / math.sqrt(fan_in)).T + lr_mul * fc.bias.double()
    if act == "lrelu":
        y = F.leaky_relu(y, 0.2) * math.sqrt(2)
    assert torch.allclose(fc(x).double(), y, atol=1e-5, rtol=1e-5)
    # Initialised N(0, 1)/lr_mul, so that the *effective* weight has std 1/√fan_in.
    big = FullyConnectedLayer(fan_in, 512, lr_multiplier=lr_mul)
    eff = big.weight.detach() * big.weight_gain
    assert float(eff.std()) == pytest.approx(1 / math.sqrt(fan_in), rel=0.05)


def test_style_affines_start_at_one_and_torgb_gain():
    layer = SynthesisLayer(8, 4, 16, resolution=8)
    assert torch.equal(layer.affine.bias, torch.ones(8))
    rgb = ToRGBLayer(32, 3, 16)
    assert rgb.weight_gain == pytest.approx(1 / math.sqrt(32))
    assert torch.equal(rgb.affine.bias, torch.ones(32))


def test_synthesis_layer_noise_modes_and_clamp():
    layer = SynthesisLayer(4, 4, 8, resolution=8, conv_clamp=256.0)
    with torch.no_grad():
        layer.noise_strength.fill_(0.5)
        layer.bias.fill_(1e4)
    x = torch.randn(2, 4, 8, 8, generator=_gen(11))
    w = torch.randn(2, 8, generator=_gen(12))
    out = layer(x, w, noise_mode="const")
    assert float(out.detach().abs().max()) == 256.0  # lrelu·√2 of 1e4 is clamped
    with torch.no_grad():
        layer.bias.zero_()
    const_a, const_b = layer(x, w, "const"), layer(x, w, "const")
    assert torch.equal(const_a, const_b)
    none = layer(x, w, "none")
    assert not torch.equal(const_a, none)
    r1 = layer(x, w, "random", generator=_gen(13))
    r2 = layer(x, w, "random", generator=_gen(13))
    assert torch.equal(r1, r2) and not torch.equal(r1, const_a)
    with pytest.raises(ValueError):
        layer(x, w, "bogus")


def test_upfirdn2d_rejects_cropping():
    with pytest.raises(ValueError):
        upfirdn2d(torch.zeros(1, 1, 4, 4), fir_filter(), padding=(-1, 0, 0, 0))


@pytest.mark.parametrize("up", [1, 2])
def test_fp16_modulated_conv_rescaling_is_neutral(up):
    # The fp16 path (SR blocks on CUDA) rescales W and s by their max-abs before demodulating;
    # in exact arithmetic that changes nothing, so fp16 must agree with fp32 to fp16 precision.
    x = torch.randn(2, 4, 6, 6, generator=_gen(14))
    weight = 50 * torch.randn(3, 4, 3, 3, generator=_gen(15))
    styles = 20 * torch.randn(2, 4, generator=_gen(16))
    kw = {"up": up, "padding": 1, "resample_filter": fir_filter(), "flip_weight": up == 1}
    ref = modulated_conv2d(x, weight, styles, **kw)
    try:
        half = modulated_conv2d(x.half(), weight, styles, **kw)
    except RuntimeError as exc:  # pragma: no cover - CPU builds without fp16 convolutions
        pytest.skip(f"fp16 convolution unavailable on this build: {exc}")
    assert half.dtype == torch.float16
    assert torch.allclose(half.float(), ref, atol=2e-2, rtol=2e-2)
