"""The PanoHead teacher behind the Teacher protocol (teachers/base.py).

For latents z (N, 512) it provides, from a :class:`PanoHeadGenerator` with official weights:

- ``trigrid(z)``: tri-grid features T_f (N, 3, 32, D, 256, 256) in PanoHead's layout;
- ``render(z, cameras, resolution)``: the super-resolved image I⁺ (PanoHead's [−1, 1] mapped to
  [0, 1]), the hair mask from a pluggable :class:`~panohair.supervision.masks.HairSegmenter` run
  on I⁺ at 512², face and background masks from the renderer's accumulated weight, the Gabor
  orientation map of I⁺, and extras (ray-distance depth, opacity, raw image);
- ``density(z, points)``: σ = softplus(σ_raw − 1), PanoHead's volume density, at world points
  (point queries: no box crop, as PanoHead's ``sample``).

Conventions (reference/panohead.md §9–§11): ws come from the mapping conditioned on the frontal
camera (as PanoHead's scripts and PTI do) with truncation ψ / cutoff from the config; noise mode
``const`` so that renders are deterministic; ray jitter and importance draws come from a
``torch.Generator`` seeded with ``config.seed`` at every call, so one (z, camera) pair always
gives the same render. The self-adaptive camera offset delta_c is off by default: teacher and
student must see the same cameras (§11); with ``camera_offset=True`` it is added as PanoHead's
``G.forward`` does, from the rendering camera.

I⁺ carries PanoHead's generated background; there is no constant backdrop, so ``background``
(the grey level a student composites over) is 0 and ``extras["opacity"]`` tells where the head is.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.errors import InputError
from panohair.geometry.cameras import frontal_camera
from panohair.student.trigrid import sampling_layout
from panohair.supervision.gabor import orientation_map
from panohair.supervision.masks import HairSegmenter, check_masks
from panohair.teachers.base import TeacherRender
from panohair.teachers.panohead.generator import PanoHeadGenerator

__all__ = ["PanoHeadTeacher", "PanoHeadTeacherConfig"]


@dataclass(frozen=True)
class PanoHeadTeacherConfig:
    truncation_psi: float = 0.7
    """Truncation ψ of the mapping (PanoHead's scripts render with 0.7)."""
    truncation_cutoff: int | None = 14
    """Layers truncated (14 = all, as PanoHead's scripts)."""
    noise_mode: str = "const"
    """Synthesis noise: const (deterministic), random or none."""
    camera_offset: bool = False
    """Add PanoHead's self-adaptive camera offset delta_c to the rendering cameras."""
    seed: int = 0
    """Seed of the ray jitter and importance draws of every render."""
    neural_rendering_resolution: int | None = None
    """Volume-rendering resolution before SR (None: the checkpoint's, 64)."""
    chunk: int | None = None
    """Rays per decoder call (None: all at once)."""
    point_chunk: int = 1 << 18
    """Points per decoder call in density queries."""
    cache_size: int = 4
    """Latents whose ws, tri-grid and background are kept between calls."""
    force_fp32: bool = False
    """Run the SR blocks in fp32 on CUDA too (PanoHead runs them in fp16 there)."""


def _resize(x: Tensor, size: int, nearest: bool = False) -> Tensor:
    """(N, C, H, W) → (N, C, size, size): area for integer down-scaling, else antialiased
    bilinear (nearest for depths, which must not blend foreground and background)."""
    if x.shape[-1] == size and x.shape[-2] == size:
        return x
    if nearest:
        return F.interpolate(x, size=(size, size), mode="nearest")
    if x.shape[-1] > size and x.shape[-1] % size == 0:
        return F.interpolate(x, size=(size, size), mode="area")
    return F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False, antialias=True)


class PanoHeadTeacher:
    """PanoHead as a teacher. ``generator``: a :class:`PanoHeadGenerator`, or the path of a
    converted checkpoint (``.safetensors``/``.json``) or of an official ``.pkl`` (converted in
    memory, with a warning). ``segmenter``: hair masks for :meth:`render` (required there)."""

    name = "panohead"
    background = 0.0

    def __init__(self, generator: PanoHeadGenerator | str | os.PathLike,
                 config: PanoHeadTeacherConfig = PanoHeadTeacherConfig(), device: str | torch.device = "cpu",
                 segmenter: HairSegmenter | None = None):
        self.device = torch.device(device)
        if not isinstance(generator, PanoHeadGenerator):
            from panohair.teachers.panohead.convert import load_generator

            generator, self.meta = load_generator(generator, self.device)
        else:
            self.meta = {}
        if config.noise_mode not in ("const", "random", "none"):
            raise InputError(f"noise mode must be const, random or none, got {config.noise_mode!r}")
        self.generator = generator.to(self.device).eval()
        self.config = config
        self.segmenter = segmenter
        self._cache: OrderedDict[bytes, tuple[Tensor, Tensor, Tensor | None]] = OrderedDict()
        self._pinned: dict[bytes, Tensor] = {}

    @property
    def z_dim(self) -> int:
        return self.generator.z_dim

    def _rng(self) -> torch.Generator:
        # A CPU generator: the same draws on every device.
        return torch.Generator().manual_seed(self.config.seed)

    def _check_z(self, z: Tensor) -> Tensor:
        if z.ndim != 2 or z.shape[1] != self.z_dim:
            raise ValueError(f"z must be (N, {self.z_dim}), got {tuple(z.shape)}")
        return z.detach().to(self.device, torch.float32)

    # ------------------------------------------------------------------ per-latent state
    def pin(self, z: Tensor, ws: Tensor) -> None:
        """From now on latent z (1, z_dim) stands for ``ws`` (1, num_ws, w_dim) instead of its
        mapping: how an inverted W+ pivot (invert/pti.py) goes through the z-keyed pipeline."""
        self._pinned[self._check_z(z)[0].cpu().numpy().tobytes()] = ws.detach().to(self.device, torch.float32)
        self.clear_cache()

    def clear_cache(self) -> None:
        """Forget every cached tri-grid and background (after the generator's weights change)."""
        self._cache.clear()

    @torch.no_grad()
    def ws(self, z: Tensor) -> Tensor:
        """ws (N, num_ws, w_dim) of latents z (N, z_dim), conditioned on the frontal camera (a
        pinned latent gives its pinned ws)."""
        z = self._check_z(z)
        if self._pinned:
            rows = [self._pinned.get(zi.cpu().numpy().tobytes()) for zi in z]
            if any(r is not None for r in rows):
                return torch.cat([r if r is not None else self.ws(zi[None]) for r, zi in zip(rows, z)])
        c = frontal_camera(z.shape[0], device=self.device)
        cfg = self.config
        return self.generator.mapping(z, c, cfg.truncation_psi, cfg.truncation_cutoff)

    @torch.no_grad()
    def _latents(self, z: Tensor) -> tuple[Tensor, Tensor, Tensor | None]:
        """ws (N, K, W), tri-grid (N, 3, 32, D, S, S), background (N, 32, 128, 128) or None,
        each latent computed once (and cached)."""
        z = self._check_z(z)
        g = self.generator
        rows = []
        for zi in z:
            key = zi.cpu().numpy().tobytes()
            if key not in self._cache:
                ws = self.ws(zi[None])
                rng = self._rng()
                # stored in the sampling layout once, not converted on every query
                trigrid = sampling_layout(g.trigrid(ws, self.config.noise_mode, rng))
                bcg = g.background(ws, self.config.noise_mode, rng)
                self._cache[key] = (ws, trigrid, bcg)
                if len(self._cache) > max(1, self.config.cache_size):
                    self._cache.popitem(last=False)
            self._cache.move_to_end(key)
            rows.append(self._cache[key])
        ws = torch.cat([r[0] for r in rows])
        trigrid = rows[0][1] if len(rows) == 1 else sampling_layout(torch.cat([r[1] for r in rows]))
        bcg = None if rows[0][2] is None else torch.cat([r[2] for r in rows])
        return ws, trigrid, bcg

    # ------------------------------------------------------------------ protocol
    @torch.no_grad()
    def trigrid(self, z: Tensor) -> Tensor:
        """Tri-grid features (N, 3, 32, D, 256, 256) (PanoHead's layout, student/trigrid.py)."""
        return self._latents(z)[1]

    @torch.no_grad()
    def query(self, z: Tensor, points: Tensor) -> dict[str, Tensor]:
        """Raw σ (N, M) and features (N, M, 32) at world points (N, M, 3), no crop."""
        trigrid = self._latents(z)[1]
        points = points.to(self.device, torch.float32)
        if points.ndim != 3 or points.shape[0] != trigrid.shape[0] or points.shape[-1] != 3:
            raise ValueError(f"points must be (N={trigrid.shape[0]}, M, 3), got {tuple(points.shape)}")
        sig, feat = [], []
        for part in points.split(self.config.point_chunk, dim=1):
            out = self.generator.query(trigrid, part)
            sig.append(out["sigma"][..., 0])
            feat.append(out["rgb"])
        return {"sigma": torch.cat(sig, 1), "features": torch.cat(feat, 1)}

    @torch.no_grad()
    def density(self, z: Tensor, points: Tensor, beta: float | None = None) -> Tensor:
        """PanoHead's density softplus(σ_raw − 1) (N, M) at points (N, M, 3). ``beta`` (the
        student's Eq. 1 scale) is accepted for the protocol and unused: PanoHead has no SDF."""
        return F.softplus(self.query(z, points)["sigma"] - 1)

    def surface_density(self, beta: float | None = None) -> float:
        """softplus(10 − 1): the raw σ level 10 at which PanoHead's own shape export places the
        surface (reference/panohead.md); ``beta`` is unused."""
        return float(F.softplus(torch.tensor(9.0)))

    @torch.no_grad()
    def images(self, z: Tensor, cameras: Tensor) -> dict[str, Tensor]:
        """PanoHead's synthesis outputs (image ∈ ≈[−1, 1] at 512², image_raw, image_depth,
        image_mask, weights, features) for latent z[i] seen by cameras[i] (N, 25)."""
        cameras = cameras.to(self.device, torch.float32)
        if cameras.ndim != 2 or cameras.shape != (z.shape[0], 25):
            raise ValueError(f"need one (25,) camera per latent, got {tuple(cameras.shape)} for {z.shape[0]} latents")
        ws, trigrid, bcg = self._latents(z)
        cfg = self.config
        out_extra = {}
        if cfg.camera_offset:
            delta = self.generator.delta_c(self._check_z(z), cameras, cfg.truncation_psi, cfg.truncation_cutoff)
            cameras = self.generator.offset_cameras(cameras, delta)
            out_extra["delta_c"] = delta
            out_extra["cameras"] = cameras  # what the image was rendered from, for projections onto it
        out = self.generator.synthesis(ws, cameras, cfg.neural_rendering_resolution, cfg.noise_mode,
                                       generator=self._rng(), chunk=cfg.chunk, trigrid=trigrid,
                                       background=bcg, force_fp32=cfg.force_fp32)
        out.update(out_extra)
        return out

    @torch.no_grad()
    def render(self, z: Tensor, cameras: Tensor, resolution: int = 512, gabor: bool = True) -> TeacherRender:
        """I⁺, masks and (optionally) the Gabor map of latent z[i] seen by cameras[i] (N, 25), at
        ``resolution``² (the SR output is 512²; other sizes are resampled)."""
        if self.segmenter is None:
            raise InputError("the PanoHead teacher needs a hair segmenter for its masks (a "
                             "face-parsing ONNX model: see panohair.supervision.masks)")
        out = self.images(z, cameras)
        image = ((out["image"].float() + 1) / 2).clamp(0, 1)  # (N, 3, 512, 512)
        hair = check_masks(self.segmenter(image), image)
        opacity = _resize(out["weights"].clamp(0, 1), image.shape[-1])
        image, hair, opacity = (_resize(x, resolution) for x in (image, hair, opacity))
        opacity = opacity.clamp(0, 1)
        hair = torch.minimum(hair, opacity)
        depth = _resize(out["image_depth"], resolution, nearest=True)
        n = image.shape[0]
        result = TeacherRender(
            image=image,
            hair_mask=hair,
            face_mask=opacity - hair,
            background=1 - opacity,
            extras={
                "depth": depth,
                "opacity": opacity,
                "hit": (opacity > 0.5).reshape(n, -1),
                "image_raw": ((out["image_raw"] + 1) / 2).clamp(0, 1),
                **{k: out[k] for k in ("delta_c", "cameras") if k in out},
            },
        )
        if gabor:
            result.gabor = orientation_map(image)
        return result
