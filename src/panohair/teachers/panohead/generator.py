"""PanoHead's generator (official ``TriPlaneGenerator``) in pure PyTorch (reference/panohead.md).

Submodules and state-dict keys are exactly the official ``G_ema``'s (§2): ``backbone.mapping``,
``backbone.synthesis.b4 … b256``, ``decoder.net.0/2``, ``torgb``, ``t_mapping``,
``bcg_synthesis.b4 … b128``, ``superresolution.block0/1`` — 295 entries for the release — so an
official state dict recovered by :mod:`panohair.teachers.panohead.convert` loads strictly. The
constructor takes the official init kwargs (§1, ``_init_kwargs`` of the checkpoint).

Data flow (shapes for the release; N latents, R = neural rendering resolution, 64):

    z (N, 512), c (N, 25) ─ mapping ─► ws (N, 14, 512)           c·c_scale conditions both mappings
    ws ─ backbone.synthesis ─► (N, 288, 256, 256) = tri-grid (N, 3, 32, D=3, 256, 256)
    rays of c ─ importance renderer (tri-grid sampling, decoder, box crop) ─► F (N, 32, R, R), W
    ws[:, :12] ─ bcg_synthesis ─► (N, 32, 128, 128) → R²;  F ← F + (1 − W)·F_bg
    F, ws[:, −1] ─ torgb ─► image_raw (N, 3, R, R);  (image_raw, F, ws) ─ SR ─► image (N, 3, 512²)

``forward`` adds the self-adaptive camera offset delta_c = t_mapping(z, c) (§11) to the
rendering camera's translation; ``synthesis`` does not (pitfall 5). Unlike the official code,
passing ``neural_rendering_resolution`` does not overwrite the stored one (pitfall 6).

The model is constructed in eval mode (like ``G_ema``), where the synthesis layers use fused
modulated convolutions (``fused_modconv_default = inference_only``).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from panohair.student.trigrid import backbone_to_trigrid, sample_trigrid
from panohair.teachers.panohead.decoder import OSGDecoder
from panohair.teachers.panohead.networks import (
    FullyConnectedLayer,
    MappingNetwork,
    StyleGAN2Backbone,
    SynthesisLayer,
    SynthesisNetwork,
    ToRGBLayer,
)
from panohair.teachers.panohead.renderer import (
    ImportanceRenderer,
    RaySampler,
    RenderOptions,
)
from panohair.teachers.panohead.superres import SuperresolutionHybrid8XDC

__all__ = [
    "FEATURE_CHANNELS",
    "RELEASE_INIT_KWARGS",
    "RELEASE_RENDERING_KWARGS",
    "PanoHeadGenerator",
    "random_init_",
]

#: Feature channels per tri-grid plane and of the decoder output.
FEATURE_CHANNELS = 32
#: Translation entries of the 25-float camera vector (cam2world row-major: [0,3], [1,3], [2,3]).
TRANSLATION_ENTRIES = (3, 7, 11)

#: The released model's rendering_kwargs (§1); a checkpoint's stored values always win.
RELEASE_RENDERING_KWARGS: dict[str, Any] = {
    "image_resolution": 512,
    "disparity_space_sampling": False,
    "clamp_mode": "softplus",
    "superresolution_module": "training.superresolution.SuperresolutionHybrid8XDC",
    "c_gen_conditioning_zero": False,
    "c_scale": 1.0,
    "superresolution_noise_mode": "none",
    "density_noise": 0.0,
    "decoder_lr_mul": 1.0,
    "decoder_activation": "none",
    "use_torgb_raw": True,
    "use_background": True,
    "sr_antialias": True,
    "triplane_depth": 3,
    "depth_resolution": 48,
    "depth_resolution_importance": 48,
    "ray_start": 2.25,
    "ray_end": 3.3,
    "box_warp": 1.0,
    "avg_camera_radius": 2.7,
    "avg_camera_pivot": [0.0, 0.0, 0.2],
}

#: The released model's init kwargs (§1).
RELEASE_INIT_KWARGS: dict[str, Any] = {
    "z_dim": 512, "c_dim": 25, "w_dim": 512, "img_resolution": 512, "img_channels": 3,
    "sr_num_fp16_res": 4, "mapping_kwargs": {"num_layers": 2},
    "rendering_kwargs": RELEASE_RENDERING_KWARGS,
    "sr_kwargs": {"channel_base": 32768, "channel_max": 512, "fused_modconv_default": "inference_only"},
    "channel_base": 32768, "channel_max": 512, "num_fp16_res": 0, "conv_clamp": None,
    "architecture": "skip", "fused_modconv_default": "inference_only",
}

_SYNTHESIS_KWARGS = ("channel_base", "channel_max", "num_fp16_res", "conv_clamp", "architecture",
                     "fused_modconv_default")
_MAPPING_KWARGS = ("num_layers", "embed_features", "layer_features", "activation",
                   "lr_multiplier", "w_avg_beta")
# The official SR module accepts and ignores channel widths, fp16 count and clamp in its kwargs
# (its widths are fixed, its clamp follows sr_num_fp16_res).
_SR_IGNORED = ("channel_base", "channel_max", "num_fp16_res", "conv_clamp")
_SR_BLOCK_KWARGS = ("fused_modconv_default", "architecture")


def _only(kwargs: Mapping[str, Any], allowed: Sequence[str], what: str) -> dict[str, Any]:
    unknown = sorted(set(kwargs) - set(allowed))
    if unknown:
        raise ValueError(f"unsupported {what} option(s): {', '.join(unknown)}")
    return dict(kwargs)


class PanoHeadGenerator(nn.Module):
    """The PanoHead generator. Arguments are the official init kwargs plus panohair extensions.

    Official: z_dim, c_dim, w_dim, img_resolution (512), img_channels, sr_num_fp16_res,
    mapping_kwargs, rendering_kwargs (default: the release's), sr_kwargs, and the synthesis
    kwargs channel_base, channel_max, num_fp16_res, conv_clamp, architecture,
    fused_modconv_default.
    Extensions (for reduced test models and for files that store them elsewhere):
    neural_rendering_resolution (the stored attribute, 64), triplane_size (256) and
    triplane_depth (D; default rendering_kwargs['triplane_depth'] or 3), sr_channels ((256, 128)),
    bcg_channel_base (channel_base // 2: 16384 for the release), camera_offset (build
    ``t_mapping``; True).
    """

    official_class: ClassVar[str] = "TriPlaneGenerator"

    def __init__(self, z_dim: int = 512, c_dim: int = 25, w_dim: int = 512, img_resolution: int = 512,
                 img_channels: int = 3, sr_num_fp16_res: int = 0,
                 mapping_kwargs: Mapping[str, Any] | None = None,
                 rendering_kwargs: Mapping[str, Any] | None = None,
                 sr_kwargs: Mapping[str, Any] | None = None, *,
                 neural_rendering_resolution: int = 64, triplane_size: int | None = None,
                 triplane_depth: int | None = None, sr_channels: Sequence[int] = (256, 128),
                 bcg_channel_base: int | None = None, camera_offset: bool = True,
                 **synthesis_kwargs: Any):
        super().__init__()
        synthesis_kwargs = _only(synthesis_kwargs, _SYNTHESIS_KWARGS, "synthesis")
        mapping_kwargs = _only(mapping_kwargs or {}, _MAPPING_KWARGS, "mapping_kwargs")
        sr_kwargs = _only(sr_kwargs or {}, _SR_IGNORED + _SR_BLOCK_KWARGS, "sr_kwargs")
        rk = copy.deepcopy(dict(RELEASE_RENDERING_KWARGS if rendering_kwargs is None else rendering_kwargs))
        rk["density_noise"] = 0.0  # training-time only; the renderer adds none
        sr_module = str(rk.get("superresolution_module", "SuperresolutionHybrid8XDC"))
        if sr_module.rsplit(".", 1)[-1] != "SuperresolutionHybrid8XDC":
            raise ValueError(f"unsupported superresolution_module {sr_module!r}")
        self.z_dim, self.c_dim, self.w_dim = z_dim, c_dim, w_dim
        self.img_resolution = img_resolution
        self.img_channels = img_channels
        self.rendering_kwargs = rk
        self.render_options = RenderOptions.from_kwargs(rk)
        self.neural_rendering_resolution = int(neural_rendering_resolution)
        self.triplane_size = int(triplane_size or rk.get("triplane_size", 256))
        self.triplane_depth = int(triplane_depth or rk.get("triplane_depth", 3))
        self.decoder_activation = str(rk.get("decoder_activation", "sigmoid"))
        self.use_torgb_raw = bool(rk.get("use_torgb_raw", False))
        self.use_background = bool(rk.get("use_background", False))
        self.camera_offset = bool(camera_offset)

        planes_channels = 3 * FEATURE_CHANNELS * self.triplane_depth
        self.backbone = StyleGAN2Backbone(z_dim, c_dim, w_dim, img_resolution=self.triplane_size,
                                          img_channels=planes_channels,
                                          mapping_kwargs=mapping_kwargs, **synthesis_kwargs)
        self.renderer = ImportanceRenderer()
        self.ray_sampler = RaySampler()
        self.superresolution = SuperresolutionHybrid8XDC(
            channels=FEATURE_CHANNELS, img_resolution=img_resolution,
            sr_num_fp16_res=sr_num_fp16_res, sr_antialias=rk.get("sr_antialias", True), w_dim=w_dim,
            block_channels=sr_channels, **{k: v for k, v in sr_kwargs.items() if k in _SR_BLOCK_KWARGS})
        self.decoder = OSGDecoder(FEATURE_CHANNELS, hidden_dim=64, output_dim=FEATURE_CHANNELS,
                                  lr_multiplier=rk.get("decoder_lr_mul", 1),
                                  activation=self.decoder_activation)
        if self.use_torgb_raw:
            self.torgb = ToRGBLayer(FEATURE_CHANNELS, 3, w_dim)
        if self.camera_offset:
            self.t_mapping = MappingNetwork(z_dim, c_dim, 3, num_ws=1, num_layers=2,
                                            lr_multiplier=1.0, last_activation="linear")
        if self.use_background:
            bcg_kwargs = dict(synthesis_kwargs)
            bcg_kwargs["channel_base"] = int(bcg_channel_base or bcg_kwargs.get("channel_base", 32768) // 2)
            self.bcg_synthesis = SynthesisNetwork(w_dim, img_resolution=self.superresolution.input_resolution,
                                                  img_channels=FEATURE_CHANNELS, **bcg_kwargs)
        self.eval()

    # ------------------------------------------------------------------ mapping
    @property
    def num_ws(self) -> int:
        return self.backbone.num_ws

    def conditioning(self, c: Tensor) -> Tensor:
        """c′ = c·c_scale (zeros with c_gen_conditioning_zero; a missing c_scale means 0). (N, 25)."""
        if self.rendering_kwargs.get("c_gen_conditioning_zero", False):
            c = torch.zeros_like(c)
        return c * self.rendering_kwargs.get("c_scale", 0)

    def mapping(self, z: Tensor, c: Tensor, truncation_psi: float = 1.0,
                truncation_cutoff: int | None = None) -> Tensor:
        """ws (N, num_ws, w_dim) for latents z (N, z_dim) conditioned on cameras c (N, 25)."""
        return self.backbone.mapping(z, self.conditioning(c), truncation_psi, truncation_cutoff)

    def delta_c(self, z: Tensor, c: Tensor, truncation_psi: float = 1.0,
                truncation_cutoff: int | None = None) -> Tensor:
        """Self-adaptive camera offset (N, 3) from t_mapping (zeros when the model has none)."""
        if not self.camera_offset:
            return torch.zeros(z.shape[0], 3, device=z.device)
        return self.t_mapping(z, self.conditioning(c), truncation_psi, truncation_cutoff)[:, 0]

    @staticmethod
    def offset_cameras(c: Tensor, delta: Tensor) -> Tensor:
        """Cameras (N, 25) with delta (N, 3) added to the cam2world translation c[3], c[7], c[11]."""
        c = c.clone()
        c[:, list(TRANSLATION_ENTRIES)] += delta.to(c.dtype)
        return c

    # ------------------------------------------------------------------ tri-grid and background
    def planes(self, ws: Tensor, noise_mode: str = "const",
               generator: torch.Generator | None = None) -> Tensor:
        """Backbone output (N, 3·32·D, S, S); channel 96p + 3c + d for D = 3 (§6.1)."""
        return self.backbone.synthesis(ws, noise_mode=noise_mode, generator=generator)

    def trigrid(self, ws: Tensor, noise_mode: str = "const",
                generator: torch.Generator | None = None) -> Tensor:
        """Tri-grid features (N, 3, 32, D, S, S) (a view of :meth:`planes`)."""
        return backbone_to_trigrid(self.planes(ws, noise_mode, generator), FEATURE_CHANNELS,
                                   self.triplane_depth)

    def background(self, ws: Tensor, noise_mode: str = "const",
                   generator: torch.Generator | None = None) -> Tensor | None:
        """Background features (N, 32, 128, 128) from ws[:, :12] (padded with the last w), or None."""
        if not self.use_background:
            return None
        k = self.bcg_synthesis.num_ws
        w = ws[:, :k]
        if w.shape[1] < k:
            w = torch.cat([w, w[:, -1:].repeat(1, k - w.shape[1], 1)], dim=1)
        return self.bcg_synthesis(w, noise_mode=noise_mode, generator=generator)

    def query(self, trigrid: Tensor, coords: Tensor) -> dict[str, Tensor]:
        """Point query without the crop: {"sigma": raw σ (N, M, 1), "rgb": features (N, M, 32)}
        at world points coords (N, M, 3) of a tri-grid (N, 3, 32, D, S, S)."""
        return self.decoder(sample_trigrid(trigrid, coords, self.render_options.box_warp))

    def sample_mixed(self, coords: Tensor, directions: Tensor | None, ws: Tensor,
                     noise_mode: str = "const") -> dict[str, Tensor]:
        """Official point query from ws: raw σ (N, M, 1) and features (N, M, 32); no crop.
        ``directions`` are accepted for API parity and unused (as in PanoHead)."""
        out = self.query(self.trigrid(ws, noise_mode), coords)
        out["coords"] = coords
        return out

    # ------------------------------------------------------------------ images
    def synthesis(self, ws: Tensor, c: Tensor, neural_rendering_resolution: int | None = None,
                  noise_mode: str = "const", generator: torch.Generator | None = None,
                  chunk: int | None = None, trigrid: Tensor | None = None,
                  background: Tensor | None = None, force_fp32: bool = False) -> dict[str, Tensor]:
        """Render ws (N, num_ws, w_dim) from cameras c (N, 25) (no camera offset).

        noise_mode applies to the backbone and background (the SR uses
        rendering_kwargs['superresolution_noise_mode']); generator: ray jitter and importance
        draws (and random noise); chunk: rays per decoder call; trigrid/background: precomputed
        :meth:`trigrid`/:meth:`background` of the same ws (saves the backbone).
        Returns image (N, 3, 512, 512) ≈ [−1, 1]; image_raw (N, 3, R, R); image_depth (N, 1, R, R)
        (ray distance); image_mask = W·1.002 − 0.001; plus panohair's ``weights`` W (N, 1, R, R)
        and ``features`` F (N, 32, R, R) after background compositing.
        """
        r = int(neural_rendering_resolution or self.neural_rendering_resolution)
        n = ws.shape[0]
        cam2world = c[:, :16].view(-1, 4, 4)
        intrinsics = c[:, 16:25].view(-1, 3, 3)
        origins, dirs = self.ray_sampler(cam2world, intrinsics, r)
        if trigrid is None:
            trigrid = self.trigrid(ws, noise_mode, generator)
        feats, depth, weights = self.renderer(trigrid, self.decoder, origins, dirs,
                                              self.render_options, generator, chunk)
        feature_image = feats.permute(0, 2, 1).reshape(n, feats.shape[-1], r, r).contiguous()
        depth_image = depth.permute(0, 2, 1).reshape(n, 1, r, r)
        weight_image = weights.permute(0, 2, 1).reshape(n, 1, r, r)
        if self.decoder_activation == "sigmoid":
            # EG3D's marcher maps sigmoid features (colours in [0, 1]) to [−1, 1].
            feature_image = feature_image * 2 - 1
        if self.use_background:
            bcg = self.background(ws, noise_mode, generator) if background is None else background
            bcg = F.interpolate(bcg, size=feature_image.shape[2:], mode="bilinear", align_corners=False,
                                antialias=self.superresolution.sr_antialias)
            feature_image = feature_image + (1 - weight_image) * bcg
        if self.use_torgb_raw:
            rgb_image = self.torgb(feature_image, ws[:, -1])
        else:
            rgb_image = feature_image[:, :3]
        sr_noise = self.rendering_kwargs.get("superresolution_noise_mode", "none")
        sr_image = self.superresolution(rgb_image, feature_image, ws, noise_mode=sr_noise,
                                        force_fp32=force_fp32)
        return {
            "image": sr_image,
            "image_raw": rgb_image,
            "image_depth": depth_image,
            "image_mask": weight_image * (1 + 2 * 0.001) - 0.001,
            "weights": weight_image,
            "features": feature_image,
        }

    def forward(self, z: Tensor, c: Tensor, truncation_psi: float = 1.0,
                truncation_cutoff: int | None = None, neural_rendering_resolution: int | None = None,
                noise_mode: str = "const", generator: torch.Generator | None = None,
                chunk: int | None = None) -> dict[str, Tensor]:
        """Official G(z, c): mapping with c, the camera offset added to c's translation, then
        :meth:`synthesis` from the offset camera. z (N, z_dim), c (N, 25)."""
        ws = self.mapping(z, c, truncation_psi, truncation_cutoff)
        c_render = self.offset_cameras(c, self.delta_c(z, c, truncation_psi, truncation_cutoff))
        return self.synthesis(ws, c_render, neural_rendering_resolution, noise_mode, generator, chunk)


@torch.no_grad()
def random_init_(model: nn.Module, generator: torch.Generator, noise_strength: float = 0.1) -> nn.Module:
    """Seeded random weights with the official initial scales (tests and benchmarks).

    FC weights N(0, 1)/lr_mul and biases N(0, 0.1)/lr_mul (+1 for style affines), convolution
    weights and constants N(0, 1), noise images N(0, 1), noise strengths N(0, noise_strength)
    (non-zero, so that the noise path is exercised), w_avg N(0, 1)·0.3. FIR filters are kept.
    """
    def randn(t: Tensor) -> Tensor:
        return torch.randn(t.shape, generator=generator, dtype=t.dtype, device="cpu").to(t.device)

    for mod in model.modules():
        if isinstance(mod, FullyConnectedLayer):
            mod.weight.copy_(randn(mod.weight) / mod.lr_multiplier)
            if mod.bias is not None:
                mod.bias.copy_(mod.bias_init + 0.1 * randn(mod.bias) / mod.lr_multiplier)
        elif isinstance(mod, SynthesisLayer):
            mod.weight.copy_(randn(mod.weight))
            mod.bias.copy_(0.1 * randn(mod.bias))
            if mod.use_noise:
                mod.noise_const.copy_(randn(mod.noise_const))
                mod.noise_strength.copy_(noise_strength * randn(mod.noise_strength))
        elif isinstance(mod, ToRGBLayer):
            mod.weight.copy_(randn(mod.weight))
            mod.bias.copy_(0.1 * randn(mod.bias))
        elif isinstance(mod, MappingNetwork) and hasattr(mod, "w_avg"):
            mod.w_avg.copy_(0.3 * randn(mod.w_avg))
        if hasattr(mod, "const") and isinstance(mod.const, nn.Parameter):
            mod.const.copy_(randn(mod.const))
    return model
