"""PanoHead's 8× super-resolution (``SuperresolutionHybrid8XDC``, reference/panohead.md §9.3).

The raw RGB (3) and the feature image (32) are resized to 128² (bilinear, align_corners False,
antialias per ``sr_antialias``), then two skip synthesis blocks up-sample: block0 32 → 256
channels at 256², block1 256 → 128 channels at 512², each adding its ToRGB (3 channels) to the
×2 up-sampled incoming RGB. Both are modulated by ws[:, −1] repeated three times (conv0, conv1,
ToRGB). With ``sr_num_fp16_res > 0`` the blocks are fp16 on CUDA and their convolutions and
ToRGBs clamp at ±256 (on every device). The noise mode is the rendering option
``superresolution_noise_mode`` (``none`` in the release).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import torch.nn.functional as F
from torch import Tensor, nn

from panohair.teachers.panohead.networks import SynthesisBlock

__all__ = ["SR_CONV_CLAMP", "SuperresolutionHybrid8XDC"]

#: Clamp of the SR convolutions and ToRGBs when they are fp16 blocks.
SR_CONV_CLAMP = 256.0


class SuperresolutionHybrid8XDC(nn.Module):
    """rgb (N, 3, R, R), features (N, C, R, R), ws (N, ≥1, w_dim) → image (N, 3, 512, 512).

    ``block_channels`` (default (256, 128), the official widths) is a panohair extension for
    reduced-size test models.
    """

    official_class: ClassVar[str] = "SuperresolutionHybrid8XDC"

    def __init__(self, channels: int, img_resolution: int, sr_num_fp16_res: int,
                 sr_antialias: bool, w_dim: int = 512, block_channels: Sequence[int] = (256, 128),
                 **block_kwargs):
        super().__init__()
        if img_resolution != 512:
            raise ValueError(f"SuperresolutionHybrid8XDC produces 512² images, not {img_resolution}²")
        use_fp16 = sr_num_fp16_res > 0
        clamp = SR_CONV_CLAMP if use_fp16 else None
        self.input_resolution = 128
        self.sr_antialias = bool(sr_antialias)
        c0, c1 = (int(c) for c in block_channels)
        self.block0 = SynthesisBlock(channels, c0, w_dim=w_dim, resolution=256, img_channels=3,
                                     is_last=False, use_fp16=use_fp16, conv_clamp=clamp, **block_kwargs)
        self.block1 = SynthesisBlock(c0, c1, w_dim=w_dim, resolution=512, img_channels=3,
                                     is_last=True, use_fp16=use_fp16, conv_clamp=clamp, **block_kwargs)

    def forward(self, rgb: Tensor, x: Tensor, ws: Tensor, noise_mode: str = "none",
                force_fp32: bool = False) -> Tensor:
        ws = ws[:, -1:, :].repeat(1, 3, 1)
        if x.shape[-1] != self.input_resolution:
            size = (self.input_resolution, self.input_resolution)
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=self.sr_antialias)
            rgb = F.interpolate(rgb, size=size, mode="bilinear", align_corners=False, antialias=self.sr_antialias)
        x, rgb = self.block0(x, rgb, ws, noise_mode=noise_mode, force_fp32=force_fp32)
        x, rgb = self.block1(x, rgb, ws, noise_mode=noise_mode, force_fp32=force_fp32)
        return rgb
