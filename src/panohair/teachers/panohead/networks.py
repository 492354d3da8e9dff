"""StyleGAN2 networks of PanoHead: mapping (with camera conditioning and truncation) and the skip
synthesis network that produces the tri-grid, the background and the super-resolution blocks
(reference/panohead.md §3–§5).

Module and parameter names equal the official ones, so that ``state_dict()`` keys are those of
the official ``G_ema`` (e.g. ``synthesis.b8.conv0.affine.weight``). Each class names the official
class it stands for in ``official_class`` (used to check and to write checkpoints).

Weight scaling happens at run time, as in the official code: a stored FC weight W is used as
(lr_mul/√fan_in)·W and its bias as lr_mul·b; the networks are initialised as the official ones
(W ~ N(0, 1)/lr_mul, style affines with bias 1), so that the effective weights have the intended
scale only through these gains. Convolution weights of synthesis layers carry no gain
(demodulation normalises them); ToRGB styles are scaled by 1/√C_in.

Noise: ``noise_mode`` ``const`` (the stored ``noise_const`` images × ``noise_strength``;
deterministic, what the teacher uses), ``random`` (fresh N(0, 1) per sample, from an optional
``torch.Generator``) or ``none``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from panohair.teachers.panohead.ops import (
    ACTIVATION_GAINS,
    FIR_TAPS,
    bias_act,
    fir_filter,
    modulated_conv2d,
    normalize_2nd_moment,
    upsample2d,
)

__all__ = [
    "NOISE_MODES",
    "FullyConnectedLayer",
    "MappingNetwork",
    "StyleGAN2Backbone",
    "SynthesisBlock",
    "SynthesisLayer",
    "SynthesisNetwork",
    "ToRGBLayer",
    "block_ws_ranges",
]

NOISE_MODES = ("const", "random", "none")


def _check_noise_mode(noise_mode: str) -> None:
    if noise_mode not in NOISE_MODES:
        raise ValueError(f"noise_mode must be one of {NOISE_MODES}, got {noise_mode!r}")


class FullyConnectedLayer(nn.Module):
    """Equalised-learning-rate linear layer: y = act(x·(g_w W)ᵀ + g_b b), g_w = lr_mul/√in, g_b = lr_mul.

    x: (N, in_features) → (N, out_features). ``linear`` uses one addmm (as the official layer);
    ``lrelu`` is leaky_relu(·, 0.2)·√2.
    """

    official_class: ClassVar[str] = "FullyConnectedLayer"

    def __init__(self, in_features: int, out_features: int, bias: bool = True,
                 activation: str = "linear", lr_multiplier: float = 1.0, bias_init: float = 0.0):
        super().__init__()
        if activation not in ACTIVATION_GAINS:
            raise ValueError(f"unsupported activation {activation!r}")
        self.in_features = in_features
        self.out_features = out_features
        self.activation = activation
        self.lr_multiplier = float(lr_multiplier)
        self.bias_init = float(bias_init)
        self.weight = nn.Parameter(torch.randn([out_features, in_features]) / lr_multiplier)
        self.bias = nn.Parameter(torch.full([out_features], np.float32(bias_init))) if bias else None
        # np.sqrt of an int, like the official gain: the same float64, hence the same float32 product.
        self.weight_gain = float(lr_multiplier / np.sqrt(in_features))
        self.bias_gain = float(lr_multiplier)

    def forward(self, x: Tensor) -> Tensor:
        w = self.weight.to(x.dtype) * self.weight_gain
        b = self.bias
        if b is not None:
            b = b.to(x.dtype)
            if self.bias_gain != 1:
                b = b * self.bias_gain
        if self.activation == "linear" and b is not None:
            return torch.addmm(b.unsqueeze(0), x, w.t())
        return bias_act(x.matmul(w.t()), b, act=self.activation)

    def extra_repr(self) -> str:
        return (f"in_features={self.in_features}, out_features={self.out_features}, "
                f"activation={self.activation}, lr_multiplier={self.lr_multiplier:g}")


class MappingNetwork(nn.Module):
    """z, c → ws (reference §4).

    x = norm2(z); y = norm2(embed(c)) (FC c_dim → embed_features, lr_mul 1); h = [x, y] through
    ``num_layers`` FCs (lr_mul ``lr_multiplier``, lrelu; the last one ``last_activation``, which
    PanoHead's camera-offset network sets to linear). Broadcast to ``num_ws`` copies; truncation
    ws[:, :cutoff] ← lerp(w_avg, ws[:, :cutoff], ψ) against the stored ``w_avg``.
    Shapes: z (N, z_dim), c (N, c_dim) → (N, num_ws, w_dim), or (N, w_dim) when num_ws is None.
    """

    official_class: ClassVar[str] = "MappingNetwork"

    def __init__(self, z_dim: int, c_dim: int, w_dim: int, num_ws: int | None,
                 num_layers: int = 8, embed_features: int | None = None,
                 layer_features: int | None = None, activation: str = "lrelu",
                 lr_multiplier: float = 0.01, w_avg_beta: float | None = 0.998,
                 last_activation: str | None = None):
        super().__init__()
        self.z_dim, self.c_dim, self.w_dim = z_dim, c_dim, w_dim
        self.num_ws = num_ws
        self.num_layers = num_layers
        self.w_avg_beta = w_avg_beta
        embed_features = w_dim if embed_features is None else embed_features
        if c_dim == 0:
            embed_features = 0
        layer_features = w_dim if layer_features is None else layer_features
        features = [z_dim + embed_features] + [layer_features] * (num_layers - 1) + [w_dim]
        if c_dim > 0:
            self.embed = FullyConnectedLayer(c_dim, embed_features)
        for idx in range(num_layers):
            act = activation if (idx < num_layers - 1 or last_activation is None) else last_activation
            layer = FullyConnectedLayer(features[idx], features[idx + 1], activation=act,
                                        lr_multiplier=lr_multiplier)
            setattr(self, f"fc{idx}", layer)
        if num_ws is not None and w_avg_beta is not None:
            self.register_buffer("w_avg", torch.zeros([w_dim]))

    def forward(self, z: Tensor, c: Tensor, truncation_psi: float = 1.0,
                truncation_cutoff: int | None = None) -> Tensor:
        x = None
        if self.z_dim > 0:
            x = normalize_2nd_moment(z.to(torch.float32))
        if self.c_dim > 0:
            y = normalize_2nd_moment(self.embed(c.to(torch.float32)))
            x = torch.cat([x, y], dim=1) if x is not None else y
        for idx in range(self.num_layers):
            x = getattr(self, f"fc{idx}")(x)
        if self.num_ws is not None:
            x = x.unsqueeze(1).repeat([1, self.num_ws, 1])
        if truncation_psi != 1:
            if not hasattr(self, "w_avg"):
                raise ValueError("truncation needs the stored w_avg (w_avg_beta is None)")
            if self.num_ws is None or truncation_cutoff is None:
                x = self.w_avg.lerp(x, truncation_psi)
            else:
                x = x.clone()
                x[:, :truncation_cutoff] = self.w_avg.lerp(x[:, :truncation_cutoff], truncation_psi)
        return x


class SynthesisLayer(nn.Module):
    """Modulated 3 × 3 convolution + noise + bias + lrelu·√2 (+ clamp), optionally up-sampling ×2.

    x: (N, in_channels, resolution/up, resolution/up), w: (N, w_dim) → (N, out_channels,
    resolution, resolution). Buffers: ``resample_filter`` (4 × 4 FIR), ``noise_const``
    (resolution²); parameters: ``weight`` (O, I, 3, 3), ``bias``, scalar ``noise_strength``.
    """

    official_class: ClassVar[str] = "SynthesisLayer"

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, resolution: int,
                 kernel_size: int = 3, up: int = 1, use_noise: bool = True,
                 activation: str = "lrelu", resample_filter: Sequence[float] = FIR_TAPS,
                 conv_clamp: float | None = None):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.w_dim = w_dim
        self.resolution = resolution
        self.up = up
        self.use_noise = use_noise
        self.activation = activation
        self.conv_clamp = conv_clamp
        self.register_buffer("resample_filter", fir_filter(resample_filter))
        self.padding = kernel_size // 2
        self.act_gain = ACTIVATION_GAINS[activation]
        self.affine = FullyConnectedLayer(w_dim, in_channels, bias_init=1)
        self.weight = nn.Parameter(torch.randn([out_channels, in_channels, kernel_size, kernel_size]))
        if use_noise:
            self.register_buffer("noise_const", torch.randn([resolution, resolution]))
            self.noise_strength = nn.Parameter(torch.zeros([]))
        self.bias = nn.Parameter(torch.zeros([out_channels]))

    def forward(self, x: Tensor, w: Tensor, noise_mode: str = "const", fused_modconv: bool = True,
                gain: float = 1.0, generator: torch.Generator | None = None) -> Tensor:
        _check_noise_mode(noise_mode)
        styles = self.affine(w)
        noise = None
        if self.use_noise and noise_mode == "random":
            gdev = generator.device if generator is not None else x.device
            noise = torch.randn([x.shape[0], 1, self.resolution, self.resolution],
                                generator=generator, device=gdev).to(x.device) * self.noise_strength
        if self.use_noise and noise_mode == "const":
            noise = self.noise_const * self.noise_strength
        # Stride-1 layers correlate (conv2d as is); the up-sampling layer's transposed
        # convolution uses the weight unflipped (reference §3).
        flip_weight = self.up == 1
        x = modulated_conv2d(x, self.weight, styles, noise, up=self.up, padding=self.padding,
                             resample_filter=self.resample_filter, flip_weight=flip_weight,
                             fused_modconv=fused_modconv)
        act_gain = self.act_gain * gain
        act_clamp = self.conv_clamp * gain if self.conv_clamp is not None else None
        return bias_act(x, self.bias.to(x.dtype), act=self.activation, gain=act_gain, clamp=act_clamp)


class ToRGBLayer(nn.Module):
    """1 × 1 modulated convolution without demodulation: y_o = Σ_i W_oi·s_i·x_i + b_o, with
    s = affine(w)/√(C_in·k²); clamp ±conv_clamp when set. x: (N, C_in, H, W) → (N, C_out, H, W)."""

    official_class: ClassVar[str] = "ToRGBLayer"

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, kernel_size: int = 1,
                 conv_clamp: float | None = None):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.w_dim = w_dim
        self.conv_clamp = conv_clamp
        self.affine = FullyConnectedLayer(w_dim, in_channels, bias_init=1)
        self.weight = nn.Parameter(torch.randn([out_channels, in_channels, kernel_size, kernel_size]))
        self.bias = nn.Parameter(torch.zeros([out_channels]))
        self.weight_gain = float(1 / np.sqrt(in_channels * (kernel_size ** 2)))

    def forward(self, x: Tensor, w: Tensor, fused_modconv: bool = True) -> Tensor:
        styles = self.affine(w) * self.weight_gain
        x = modulated_conv2d(x, self.weight, styles, demodulate=False, fused_modconv=fused_modconv)
        return bias_act(x, self.bias.to(x.dtype), clamp=self.conv_clamp)


class SynthesisBlock(nn.Module):
    """One resolution of the skip generator.

    in_channels = 0: a learned constant (out_channels, r, r) → conv1; otherwise conv0 (×2
    up-sampling) → conv1. With the ``skip`` architecture (or on the last block) a ToRGB adds
    to the ×2 up-sampled incoming image. ws: (N, num_conv + num_torgb, w_dim), consumed in order
    conv0, conv1, torgb. x: (N, in_channels, r/2, r/2) or None; img: (N, img_channels, r/2, r/2)
    or None. Returns x (N, out_channels, r, r) and img (N, img_channels, r, r) (float32).
    fp16 (``use_fp16``) is used on CUDA only, as the official blocks do.
    """

    official_class: ClassVar[str] = "SynthesisBlock"

    def __init__(self, in_channels: int, out_channels: int, w_dim: int, resolution: int,
                 img_channels: int, is_last: bool, architecture: str = "skip",
                 resample_filter: Sequence[float] = FIR_TAPS, conv_clamp: float | None = None,
                 use_fp16: bool = False, fused_modconv_default: bool | str = True):
        super().__init__()
        if architecture not in ("orig", "skip"):
            raise ValueError(f"synthesis architecture {architecture!r} is not supported "
                             "(PanoHead uses 'skip')")
        self.in_channels, self.out_channels = in_channels, out_channels
        self.w_dim = w_dim
        self.resolution = resolution
        self.img_channels = img_channels
        self.is_last = is_last
        self.architecture = architecture
        self.use_fp16 = use_fp16
        self.fused_modconv_default = fused_modconv_default
        self.register_buffer("resample_filter", fir_filter(resample_filter))
        self.num_conv = 0
        self.num_torgb = 0
        if in_channels == 0:
            self.const = nn.Parameter(torch.randn([out_channels, resolution, resolution]))
        if in_channels != 0:
            self.conv0 = SynthesisLayer(in_channels, out_channels, w_dim, resolution, up=2,
                                        resample_filter=resample_filter, conv_clamp=conv_clamp)
            self.num_conv += 1
        self.conv1 = SynthesisLayer(out_channels, out_channels, w_dim, resolution,
                                    conv_clamp=conv_clamp)
        self.num_conv += 1
        if is_last or architecture == "skip":
            self.torgb = ToRGBLayer(out_channels, img_channels, w_dim, conv_clamp=conv_clamp)
            self.num_torgb += 1

    def forward(self, x: Tensor | None, img: Tensor | None, ws: Tensor, noise_mode: str = "const",
                force_fp32: bool = False, fused_modconv: bool | str | None = None,
                generator: torch.Generator | None = None) -> tuple[Tensor, Tensor | None]:
        w_iter = iter(ws.unbind(dim=1))
        if ws.device.type != "cuda":
            force_fp32 = True
        dtype = torch.float16 if self.use_fp16 and not force_fp32 else torch.float32
        if fused_modconv is None:
            fused_modconv = self.fused_modconv_default
        if fused_modconv == "inference_only":
            fused_modconv = not self.training
        fused = bool(fused_modconv)
        kw = {"noise_mode": noise_mode, "fused_modconv": fused, "generator": generator}
        if self.in_channels == 0:
            x = self.const.to(dtype=dtype).unsqueeze(0).repeat([ws.shape[0], 1, 1, 1])
            x = self.conv1(x, next(w_iter), **kw)
        else:
            x = x.to(dtype=dtype)
            x = self.conv0(x, next(w_iter), **kw)
            x = self.conv1(x, next(w_iter), **kw)
        if img is not None:
            img = upsample2d(img, self.resample_filter)
        if self.num_torgb:
            y = self.torgb(x, next(w_iter), fused_modconv=fused).to(torch.float32)
            img = img.add_(y) if img is not None else y
        return x, img


def block_ws_ranges(blocks: Sequence[SynthesisBlock]) -> list[tuple[int, int]]:
    """(start, stop) of the ws slice each block consumes: ws[idx : idx + num_conv + num_torgb],
    then idx advances by num_conv (its ToRGB shares the next block's first w)."""
    out, idx = [], 0
    for block in blocks:
        out.append((idx, idx + block.num_conv + block.num_torgb))
        idx += block.num_conv
    return out


class SynthesisNetwork(nn.Module):
    """Skip generator over resolutions 4, 8, …, img_resolution with C_r = min(channel_base/r,
    channel_max) channels. ws: (N, num_ws, w_dim) → img (N, img_channels, R, R), no final
    activation. num_ws = Σ num_conv + 1 (14 for R = 256, 12 for R = 128). Blocks at
    resolutions ≥ max(2^(log2 R + 1 − num_fp16_res), 8) are marked fp16 (used on CUDA only)."""

    official_class: ClassVar[str] = "SynthesisNetwork"

    def __init__(self, w_dim: int, img_resolution: int, img_channels: int,
                 channel_base: int = 32768, channel_max: int = 512, num_fp16_res: int = 4,
                 **block_kwargs):
        super().__init__()
        log2 = int(math.log2(img_resolution))
        if img_resolution < 4 or 2 ** log2 != img_resolution:
            raise ValueError(f"img_resolution must be a power of 2 ≥ 4, got {img_resolution}")
        self.w_dim = w_dim
        self.img_resolution = img_resolution
        self.img_channels = img_channels
        self.num_fp16_res = num_fp16_res
        self.block_resolutions = [2 ** i for i in range(2, log2 + 1)]
        channels = {res: min(channel_base // res, channel_max) for res in self.block_resolutions}
        fp16_resolution = max(2 ** (log2 + 1 - num_fp16_res), 8)
        self.num_ws = 0
        for res in self.block_resolutions:
            in_channels = channels[res // 2] if res > 4 else 0
            block = SynthesisBlock(in_channels, channels[res], w_dim=w_dim, resolution=res,
                                   img_channels=img_channels, is_last=res == img_resolution,
                                   use_fp16=res >= fp16_resolution, **block_kwargs)
            self.num_ws += block.num_conv
            if res == img_resolution:
                self.num_ws += block.num_torgb
            setattr(self, f"b{res}", block)

    @property
    def blocks(self) -> list[SynthesisBlock]:
        return [getattr(self, f"b{res}") for res in self.block_resolutions]

    def forward(self, ws: Tensor, noise_mode: str = "const", **block_kwargs) -> Tensor:
        if ws.ndim != 3 or ws.shape[1] < self.num_ws or ws.shape[2] != self.w_dim:
            raise ValueError(f"ws must be (N, ≥{self.num_ws}, {self.w_dim}), got {tuple(ws.shape)}")
        ws = ws.to(torch.float32)
        x = img = None
        for block, (start, stop) in zip(self.blocks, block_ws_ranges(self.blocks)):
            x, img = block(x, img, ws.narrow(1, start, stop - start), noise_mode=noise_mode,
                           **block_kwargs)
        return img


class StyleGAN2Backbone(nn.Module):
    """The tri-grid backbone (official ``backbone``, a StyleGAN2 ``Generator``): ``synthesis``
    and ``mapping`` submodules; num_ws from the synthesis network."""

    official_class: ClassVar[str] = "Generator"

    def __init__(self, z_dim: int, c_dim: int, w_dim: int, img_resolution: int, img_channels: int,
                 mapping_kwargs: dict | None = None, **synthesis_kwargs):
        super().__init__()
        self.z_dim, self.c_dim, self.w_dim = z_dim, c_dim, w_dim
        self.img_resolution = img_resolution
        self.img_channels = img_channels
        self.synthesis = SynthesisNetwork(w_dim=w_dim, img_resolution=img_resolution,
                                          img_channels=img_channels, **synthesis_kwargs)
        self.num_ws = self.synthesis.num_ws
        self.mapping = MappingNetwork(z_dim=z_dim, c_dim=c_dim, w_dim=w_dim, num_ws=self.num_ws,
                                      **(mapping_kwargs or {}))
