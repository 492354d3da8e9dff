"""StyleGAN2 operators as PanoHead's generator uses them (reference/panohead.md §3).

Written from the reference's description, not from PanoHead/EG3D code. Each function mirrors the
arithmetic *and the order of operations* of the official CPU code path, so that a converted
checkpoint gives the official numbers (float32 rounding included), not just equal-in-theory ones.

- :func:`bias_act`: add bias, activation (``linear`` or ``lrelu`` with slope 0.2), multiply by the
  activation's gain (√2 for lrelu), then clamp to ±clamp when one is set.
- :func:`fir_filter`: the 4 × 4 FIR filter k = aᵀa / Σ(aᵀa), a = (1, 3, 3, 1).
- :func:`upfirdn2d`: zero insertion, padding, depthwise correlation with the flipped filter scaled
  by gain (filter · gain^(ndim/2)).
- :func:`upsample2d`: the skip-image ×2 up-sampling (padding 2 before, 1 after, gain 4).
- :func:`conv2d_resample`: a stride-1 convolution, or the ×2 up-sampling convolution (transposed
  convolution, stride 2, weight axes swapped and not flipped, then a FIR pass with padding 1 and
  gain 4).
- :func:`modulated_conv2d`: modulation by per-sample styles, demodulation d_o = (Σ W′² + 1e-8)^-½,
  noise, in the fused (grouped, per-sample weights) or unfused execution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "ACTIVATION_GAINS",
    "FIR_TAPS",
    "LRELU_SLOPE",
    "bias_act",
    "conv2d_resample",
    "fir_filter",
    "modulated_conv2d",
    "normalize_2nd_moment",
    "upfirdn2d",
    "upsample2d",
]

#: Taps of the separable FIR kernel used for every ×2 up-sampling.
FIR_TAPS = (1.0, 3.0, 3.0, 1.0)
LRELU_SLOPE = 0.2
#: Default gain of each activation (keeps the output variance of a unit input near 1).
ACTIVATION_GAINS = {"linear": 1.0, "lrelu": math.sqrt(2.0)}


def normalize_2nd_moment(x: Tensor, dim: int = 1, eps: float = 1e-8) -> Tensor:
    """v / sqrt(mean(v²) + eps) along ``dim`` (per sample). x: (N, C) → (N, C)."""
    return x * (x.square().mean(dim=dim, keepdim=True) + eps).rsqrt()


def bias_act(x: Tensor, b: Tensor | None = None, act: str = "linear", gain: float | None = None,
             clamp: float | None = None, dim: int = 1) -> Tensor:
    """Bias, activation, gain, clamp — in that order.

    x: any shape; b: (x.shape[dim],) or None; act: ``linear`` or ``lrelu``; gain: None for the
    activation's default (:data:`ACTIVATION_GAINS`); clamp: None (no clamp) or a bound ≥ 0.
    """
    if act not in ACTIVATION_GAINS:
        raise ValueError(f"unsupported activation {act!r}")
    if b is not None:
        x = x + b.reshape([-1 if i == dim else 1 for i in range(x.ndim)])
    if act == "lrelu":
        x = F.leaky_relu(x, LRELU_SLOPE)
    gain = ACTIVATION_GAINS[act] if gain is None else float(gain)
    if gain != 1:
        x = x * gain
    if clamp is not None and clamp >= 0:
        x = x.clamp(-clamp, clamp)
    return x


def fir_filter(taps: Sequence[float] = FIR_TAPS, device=None) -> Tensor:
    """The normalised 2-D FIR kernel aᵀa / Σ(aᵀa): (4, 4) float32 for the default taps (sum 1)."""
    a = torch.as_tensor(taps, dtype=torch.float32, device=device)
    f = torch.outer(a, a)
    return f / f.sum()


def upfirdn2d(x: Tensor, f: Tensor, up: int = 1, padding: Sequence[int] = (0, 0, 0, 0),
              gain: float = 1.0) -> Tensor:
    """Up-sample by zero insertion, pad, correlate with the flipped FIR filter (depthwise).

    x: (N, C, H, W); f: (fh, fw) filter; up: integer factor (input sample i → output up·i);
    padding: (x0, x1, y0, y1) ≥ 0 zeros added before/after along W and H after the insertion;
    gain: overall scale (the filter is multiplied by gain^(f.ndim/2) = gain for a 2-D filter).
    Returns (N, C, H·up + y0 + y1 − fh + 1, W·up + x0 + x1 − fw + 1).
    """
    n, c, h, w = x.shape
    px0, px1, py0, py1 = (int(p) for p in padding)
    if min(px0, px1, py0, py1) < 0:
        raise ValueError("negative padding (cropping) is not needed by PanoHead and not supported")
    if up > 1:
        x = x.reshape(n, c, h, 1, w, 1)
        x = F.pad(x, [0, up - 1, 0, 0, 0, up - 1])
        x = x.reshape(n, c, h * up, w * up)
    x = F.pad(x, [px0, px1, py0, py1])
    k = f * (gain ** (f.ndim / 2))
    k = k.to(x.dtype).flip(list(range(k.ndim)))
    k = k[None, None].repeat([c, 1] + [1] * k.ndim)
    return F.conv2d(x, k, groups=c)


def upsample2d(x: Tensor, f: Tensor, up: int = 2) -> Tensor:
    """The skip image's ×``up`` up-sampling: (N, C, H, W) → (N, C, up·H, up·W).

    Zero insertion, then padding (fw + up − 1)//2 before and (fw − up)//2 after (2 and 1 for the
    4-tap filter), then correlation with up²·k.
    """
    fw = f.shape[-1]
    fh = f.shape[0]
    p = [(fw + up - 1) // 2, (fw - up) // 2, (fh + up - 1) // 2, (fh - up) // 2]
    return upfirdn2d(x, f, up=up, padding=p, gain=up * up)


def conv2d_resample(x: Tensor, w: Tensor, f: Tensor | None = None, up: int = 1, padding: int = 0,
                    groups: int = 1, flip_weight: bool = True) -> Tensor:
    """Convolution with optional ×2 up-sampling, as the synthesis layers need it.

    x: (N, groups·I, H, W); w: (groups·O, I, kh, kw); f: FIR filter (needed when up = 2).
    up = 1: 2-D correlation (PyTorch's conv2d), zero padding ``padding``; ``flip_weight=False``
    flips the kernel first (true convolution). up = 2 (the up-sampling layers, which pass
    ``flip_weight=False``): transposed convolution, stride 2, weight axes (O, I) swapped per group
    and *not* flipped, output 2H + kh − 2; then :func:`upfirdn2d` with padding
    (fw + 1)//2 + padding − (kw − 1) = 1 on each side and gain 4: output exactly 2H for kh = 3.
    Returns (N, groups·O, H′, W′).
    """
    out_channels, in_per_group, kh, kw = w.shape
    if up == 1:
        if not flip_weight and (kh > 1 or kw > 1):
            w = w.flip([2, 3])
        return F.conv2d(x, w, padding=padding, groups=groups)
    if up != 2 or f is None:
        raise ValueError("only stride-1 and ×2 up-sampling convolutions (with a FIR filter) are supported")
    fh, fw = f.shape
    px0 = padding + (fw + up - 1) // 2 - (kw - 1)
    px1 = padding + (fw - up) // 2 - (kw - up)
    py0 = padding + (fh + up - 1) // 2 - (kh - 1)
    py1 = padding + (fh - up) // 2 - (kh - up)
    if min(px0, px1, py0, py1) < 0:
        raise ValueError(f"unsupported kernel size {kh}x{kw} for the up-sampling convolution")
    if groups == 1:
        wt = w.transpose(0, 1)
    else:
        wt = w.reshape(groups, out_channels // groups, in_per_group, kh, kw).transpose(1, 2)
        wt = wt.reshape(groups * in_per_group, out_channels // groups, kh, kw)
    # A transposed convolution is a true convolution of the zero-inserted input; using the
    # weight unflipped here is what makes it PanoHead's (the layers pass flip_weight=False).
    if flip_weight:
        wt = wt.flip([2, 3])
    x = F.conv_transpose2d(x, wt, stride=up, groups=groups)
    return upfirdn2d(x, f, padding=[px0, px1, py0, py1], gain=up * up)


def modulated_conv2d(x: Tensor, weight: Tensor, styles: Tensor, noise: Tensor | None = None,
                     up: int = 1, padding: int = 0, resample_filter: Tensor | None = None,
                     demodulate: bool = True, flip_weight: bool = True,
                     fused_modconv: bool = True) -> Tensor:
    """Modulated (and demodulated) convolution with per-sample styles.

    x: (N, I, H, W); weight: (O, I, kh, kw); styles: (N, I); noise: broadcastable to the output
    (N, O, H′, W′) or None. W′ = W·s_i; with ``demodulate`` d_o = (Σ_{i,k} W′² + 1e-8)^-½ scales
    output channel o. No separate weight gain: demodulation makes the result scale-free.
    ``fused_modconv``: one grouped convolution with per-sample weights (PanoHead's mode in eval);
    else scale the input by s, convolve with W, scale by d (same numbers up to rounding).
    In float16 (CUDA SR blocks) W and s are first rescaled by their max-abs (neutral in exact
    arithmetic; keeps fp16 in range). Returns (N, O, H′, W′) in x's dtype.
    """
    batch = x.shape[0]
    _, in_channels, kh, kw = weight.shape
    if x.dtype == torch.float16 and demodulate:
        weight = weight * (1 / math.sqrt(in_channels * kh * kw)
                           / weight.norm(float("inf"), dim=[1, 2, 3], keepdim=True))
        styles = styles / styles.norm(float("inf"), dim=1, keepdim=True)

    w = None
    dcoefs = None
    if demodulate or fused_modconv:
        w = weight.unsqueeze(0) * styles.reshape(batch, 1, -1, 1, 1)  # (N, O, I, kh, kw)
    if demodulate:
        dcoefs = (w.square().sum(dim=[2, 3, 4]) + 1e-8).rsqrt()  # (N, O)
    if demodulate and fused_modconv:
        w = w * dcoefs.reshape(batch, -1, 1, 1, 1)

    if not fused_modconv:
        x = x * styles.to(x.dtype).reshape(batch, -1, 1, 1)
        x = conv2d_resample(x, weight.to(x.dtype), resample_filter, up=up, padding=padding,
                            flip_weight=flip_weight)
        if demodulate and noise is not None:
            x = torch.addcmul(noise.to(x.dtype), x, dcoefs.to(x.dtype).reshape(batch, -1, 1, 1))
        elif demodulate:
            x = x * dcoefs.to(x.dtype).reshape(batch, -1, 1, 1)
        elif noise is not None:
            x = x.add_(noise.to(x.dtype))
        return x

    x = x.reshape(1, -1, *x.shape[2:])
    w = w.reshape(-1, in_channels, kh, kw)
    x = conv2d_resample(x, w.to(x.dtype), resample_filter, up=up, padding=padding, groups=batch,
                        flip_weight=flip_weight)
    x = x.reshape(batch, -1, *x.shape[2:])
    if noise is not None:
        x = x.add_(noise)
    return x
