"""PanoHead's rays, importance renderer and ray marcher (reference/panohead.md §8).

Why not :mod:`panohair.render.rays` / :mod:`panohair.render.volume`: those implement the same
scheme for the student in a reformulated, numerically friendlier way (rotation-only ray
directions, transmittance as exp(−Σσδ), a CDF forced to end at 1, clamped in-bin fractions,
deterministic mid-point jitter). They agree with PanoHead in exact arithmetic but not in float32
rounding, and the teacher must reproduce the official renders. So this module follows the
official order of operations instead:

- rays: pixel centres u = (j + ½)/R, v = (i + ½)/R; camera-space (x, y, 1) from the normalised
  intrinsics (skew kept); world direction normalise(cam2world·[x, y, 1, 1] − origin);
- coarse depths: linspace(start, end, S) + U(0, 1)·Δ with Δ = (end − start)/(S − 1);
- box crop (rendering only): σ_raw := −1000 where |x| or |z| > box_warp/2 − triplane_crop;
- marcher: interval mid-points of features, σ_raw and t; σ = softplus(σ_mid − 1);
  α = 1 − exp(−σδ); T_i = Π_{j<i}(1 − α_j + 1e-10); w = αT; depth = Σwt/Σw, NaN → +∞, clamped to
  the batch's [min t, max t];
- importance: the coarse weights max-pooled (2, 1, pad 1), avg-pooled (2, 1), + 0.01, entries
  1 … S − 3 as the pdf (+1e-5) over the intervals between coarse mid-points; inverse-CDF with
  U(0, 1) draws (not stratified), a CDF step below 1e-5 replaced by 1; merged and sorted with the
  coarse samples (48 + 48 = 96 in the release).

Randomness comes from an optional ``torch.Generator`` (the official code uses the global RNG);
all draws are made up front for all rays, so ``chunk`` (rays per model call) changes memory, not
results.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from panohair.errors import InputError
from panohair.student.trigrid import sample_trigrid

__all__ = [
    "CROP_SIGMA",
    "ImportanceRenderer",
    "MipRayMarcher2",
    "RaySampler",
    "RenderOptions",
    "box_crop",
    "importance_depths",
    "march",
    "render_trigrid",
    "sample_pdf",
    "sample_rays",
    "stratified_depths",
]

#: Raw density given to samples outside the crop box (softplus(−1001) = 0 in float32).
CROP_SIGMA = -1000.0

Model = Callable[[Tensor], dict[str, Tensor]]


@dataclass(frozen=True)
class RenderOptions:
    """The rendering_kwargs entries the renderer reads (defaults: the released model, §1)."""

    depth_resolution: int = 48
    depth_resolution_importance: int = 48
    ray_start: float = 2.25
    ray_end: float = 3.3
    box_warp: float = 1.0
    clamp_mode: str = "softplus"
    disparity_space_sampling: bool = False
    triplane_crop: float = 0.1

    @classmethod
    def from_kwargs(cls, kw: Mapping) -> RenderOptions:
        """Options from a rendering_kwargs dict; InputError for values this renderer lacks."""
        opts = cls(**{k: kw[k] for k in cls.__dataclass_fields__ if k in kw})
        if opts.ray_start == "auto" or opts.ray_end == "auto":
            raise InputError("rendering_kwargs ray_start/ray_end 'auto' are not supported "
                             "(PanoHead uses fixed 2.25 and 3.3)")
        if opts.clamp_mode != "softplus":
            raise InputError(f"rendering_kwargs clamp_mode {opts.clamp_mode!r} is not supported "
                             "(PanoHead uses 'softplus')")
        if opts.depth_resolution < 2:
            raise InputError(f"depth_resolution must be at least 2, got {opts.depth_resolution}")
        if opts.depth_resolution_importance > 0 and opts.depth_resolution < 4:
            raise InputError("importance sampling needs depth_resolution of at least 4")
        return opts


def _rand(shape: tuple[int, ...], generator: torch.Generator | None, device, dtype) -> Tensor:
    """U(0, 1) draws from ``generator`` (on its own device) or the global RNG, on ``device``."""
    if generator is None:
        return torch.rand(shape, device=device, dtype=dtype)
    return torch.rand(shape, generator=generator, device=generator.device, dtype=dtype).to(device)


# --------------------------------------------------------------------------------------------
# Rays and depths
# --------------------------------------------------------------------------------------------

def sample_rays(cam2world: Tensor, intrinsics: Tensor, resolution: int) -> tuple[Tensor, Tensor]:
    """PanoHead's ray sampler. cam2world (N, 4, 4), intrinsics (N, 3, 3) normalised.

    Returns origins (N, R², 3) and unit directions (N, R², 3), pixels row-major (i·R + j).
    """
    n = cam2world.shape[0]
    dev = cam2world.device
    m = resolution * resolution
    ar = torch.arange(resolution, dtype=torch.float32, device=dev)
    uv = torch.stack(torch.meshgrid(ar, ar, indexing="ij")) * (1.0 / resolution) + (0.5 / resolution)
    uv = uv.flip(0).reshape(2, -1).transpose(1, 0).unsqueeze(0).repeat(n, 1, 1)  # (N, M, 2): (u, v)
    x_cam, y_cam = uv[:, :, 0].view(n, -1), uv[:, :, 1].view(n, -1)
    z_cam = torch.ones((n, m), device=dev)
    fx, fy = intrinsics[:, 0, 0, None], intrinsics[:, 1, 1, None]
    cx, cy, sk = intrinsics[:, 0, 2, None], intrinsics[:, 1, 2, None], intrinsics[:, 0, 1, None]
    x_lift = (x_cam - cx + cy * sk / fy - sk * y_cam / fy) / fx * z_cam
    y_lift = (y_cam - cy) / fy * z_cam
    cam_points = torch.stack((x_lift, y_lift, z_cam, torch.ones_like(z_cam)), dim=-1)
    world = torch.bmm(cam2world, cam_points.permute(0, 2, 1)).permute(0, 2, 1)[:, :, :3]
    origins_world = cam2world[:, :3, 3]
    dirs = F.normalize(world - origins_world[:, None, :], dim=2)
    origins = origins_world.unsqueeze(1).repeat(1, dirs.shape[1], 1)
    return origins, dirs


def stratified_depths(n: int, m: int, opts: RenderOptions, device, u: Tensor) -> Tensor:
    """Coarse depths (N, M, S, 1): linspace(start, end, S) + u·Δ, u (N, M, S, 1) in [0, 1).

    With disparity-space sampling the same jitter is applied in [0, 1] and mapped to
    1 / (1/start·(1 − s) + 1/end·s).
    """
    s = opts.depth_resolution
    if opts.disparity_space_sampling:
        d = torch.linspace(0, 1, s, device=device).reshape(1, 1, s, 1).repeat(n, m, 1, 1)
        d = d + u * (1.0 / (s - 1))
        return 1.0 / (1.0 / opts.ray_start * (1.0 - d) + 1.0 / opts.ray_end * d)
    d = torch.linspace(opts.ray_start, opts.ray_end, s, device=device).reshape(1, 1, s, 1).repeat(n, m, 1, 1)
    delta = (opts.ray_end - opts.ray_start) / (s - 1)
    return d + u * delta


def sample_pdf(bins: Tensor, weights: Tensor, u: Tensor, eps: float = 1e-5) -> Tensor:
    """Inverse-CDF samples. bins: (B, K + 1) edges (extra trailing edges are unused);
    weights: (B, K); u: (B, n) in [0, 1). Returns (B, n) depths (no gradient is needed)."""
    n_rays, k = weights.shape
    weights = weights + eps
    pdf = weights / torch.sum(weights, -1, keepdim=True)
    cdf = torch.cumsum(pdf, -1)
    cdf = torch.cat([torch.zeros_like(cdf[:, :1]), cdf], -1)  # (B, K + 1)
    u = u.contiguous()
    inds = torch.searchsorted(cdf, u, right=True)
    below = torch.clamp_min(inds - 1, 0)
    above = torch.clamp_max(inds, k)
    n = u.shape[-1]
    inds_sampled = torch.stack([below, above], -1).view(n_rays, 2 * n)
    cdf_g = torch.gather(cdf, 1, inds_sampled).view(n_rays, n, 2)
    bins_g = torch.gather(bins, 1, inds_sampled).view(n_rays, n, 2)
    denom = cdf_g[..., 1] - cdf_g[..., 0]
    denom = torch.where(denom < eps, torch.ones_like(denom), denom)
    return bins_g[..., 0] + (u - cdf_g[..., 0]) / denom * (bins_g[..., 1] - bins_g[..., 0])


def importance_depths(depths: Tensor, weights: Tensor, u: Tensor) -> Tensor:
    """Fine depths (N, M, n, 1) from coarse depths (N, M, S, 1), their marcher weights
    (N, M, S − 1, 1) and draws u (N·M, n). Detached."""
    with torch.no_grad():
        n, m, s, _ = depths.shape
        z = depths.reshape(n * m, s)
        w = weights.reshape(n * m, -1)
        w = F.max_pool1d(w.unsqueeze(1).float(), 2, 1, padding=1)
        w = F.avg_pool1d(w, 2, 1).squeeze(1)
        w = w + 0.01
        z_mid = 0.5 * (z[:, :-1] + z[:, 1:])
        fine = sample_pdf(z_mid, w[:, 1:-1], u)
        return fine.detach().reshape(n, m, u.shape[-1], 1)


# --------------------------------------------------------------------------------------------
# Ray marching
# --------------------------------------------------------------------------------------------

def march(colors: Tensor, densities: Tensor, depths: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """MipRayMarcher2 over S sorted samples (S − 1 intervals).

    colors: (N, M, S, C); densities: (N, M, S, 1) raw σ; depths: (N, M, S, 1).
    Returns composite features (N, M, C), depth Σw t/Σw (N, M, 1) with NaN → +∞ (not yet
    clamped; see :func:`render_trigrid`), and weights (N, M, S − 1, 1).
    """
    deltas = depths[:, :, 1:] - depths[:, :, :-1]
    colors_mid = (colors[:, :, :-1] + colors[:, :, 1:]) / 2
    densities_mid = (densities[:, :, :-1] + densities[:, :, 1:]) / 2
    depths_mid = (depths[:, :, :-1] + depths[:, :, 1:]) / 2
    # PanoHead's density activation: softplus with an activation bias of −1.
    densities_mid = F.softplus(densities_mid - 1)
    alpha = 1 - torch.exp(-(densities_mid * deltas))
    alpha_shifted = torch.cat([torch.ones_like(alpha[:, :, :1]), 1 - alpha + 1e-10], -2)
    weights = alpha * torch.cumprod(alpha_shifted, -2)[:, :, :-1]
    composite = torch.sum(weights * colors_mid, -2)
    total = weights.sum(2)
    depth = torch.nan_to_num(torch.sum(weights * depths_mid, -2) / total, float("inf"))
    return composite, depth, weights


def box_crop(sigma: Tensor, coords: Tensor, opts: RenderOptions) -> Tensor:
    """σ_raw (N, P, 1) with −1000 where |x| > b or |z| > b, b = box_warp/2 − triplane_crop, for
    points coords (N, P, 3). y is not restricted. Rendering only (not point queries)."""
    bound = opts.box_warp / 2 - opts.triplane_crop
    outside = (coords[..., 0:1].abs() > bound) | (coords[..., 2:3].abs() > bound)
    return torch.where(outside, torch.full_like(sigma, CROP_SIGMA), sigma)


def _run(model: Model, origins: Tensor, dirs: Tensor, depths: Tensor,
         opts: RenderOptions) -> tuple[Tensor, Tensor]:
    """Model at depths (N, M, S, 1) along rays (N, M, 3): features (N, M, S, C), σ (N, M, S, 1)."""
    n, m, s, _ = depths.shape
    coords = (origins.unsqueeze(-2) + depths * dirs.unsqueeze(-2)).reshape(n, -1, 3)
    out = model(coords)
    sigma = box_crop(out["sigma"], coords, opts)
    return out["rgb"].reshape(n, m, s, -1), sigma.reshape(n, m, s, 1)


def render_trigrid(model: Model, origins: Tensor, dirs: Tensor, opts: RenderOptions,
                   generator: torch.Generator | None = None,
                   chunk: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Coarse + importance rendering of rays through a point model.

    model: coords (N, P, 3) → {"sigma": (N, P, 1) raw, "rgb": (N, P, C)} (e.g. tri-grid sampling
    + decoder); origins, dirs: (N, M, 3). chunk: rays per model call (None: all at once).
    Returns features (N, M, C), depth (N, M, 1) clamped to the [min, max] of all sample depths,
    and accumulated weight (N, M, 1).
    """
    n, m, _ = origins.shape
    dev = origins.device
    s, s_fine = opts.depth_resolution, opts.depth_resolution_importance
    u_coarse = _rand((n, m, s, 1), generator, dev, torch.float32)
    u_fine = _rand((n * m, s_fine), generator, dev, torch.float32) if s_fine > 0 else None
    chunk = m if chunk is None else max(1, int(chunk))
    feats, depths_out, totals = [], [], []
    t_min = t_max = None
    for start in range(0, m, chunk):
        sl = slice(start, min(start + chunk, m))
        o, d = origins[:, sl], dirs[:, sl]
        mc = o.shape[1]
        depths = stratified_depths(n, mc, opts, dev, u_coarse[:, sl])
        colors, sigma = _run(model, o, d, depths, opts)
        if s_fine > 0:
            _, _, w = march(colors, sigma, depths)
            rows = (torch.arange(n, device=dev)[:, None] * m + torch.arange(start, start + mc, device=dev)).reshape(-1)
            fine = importance_depths(depths, w, u_fine[rows])
            colors_f, sigma_f = _run(model, o, d, fine, opts)
            depths = torch.cat([depths, fine], dim=-2)
            colors = torch.cat([colors, colors_f], dim=-2)
            sigma = torch.cat([sigma, sigma_f], dim=-2)
            _, order = torch.sort(depths, dim=-2)
            depths = torch.gather(depths, -2, order)
            colors = torch.gather(colors, -2, order.expand(-1, -1, -1, colors.shape[-1]))
            sigma = torch.gather(sigma, -2, order)
        rgb, depth, w = march(colors, sigma, depths)
        feats.append(rgb)
        depths_out.append(depth)
        totals.append(w.sum(2))
        lo, hi = depths.min(), depths.max()
        t_min = lo if t_min is None else torch.minimum(t_min, lo)
        t_max = hi if t_max is None else torch.maximum(t_max, hi)
    depth = torch.clamp(torch.cat(depths_out, 1), t_min, t_max)
    return torch.cat(feats, 1), depth, torch.cat(totals, 1)


# --------------------------------------------------------------------------------------------
# Parameter-free modules (named like the official ones; they hold no tensors)
# --------------------------------------------------------------------------------------------

class MipRayMarcher2(nn.Module):
    """The ray marcher (:func:`march`); no parameters."""

    official_class: ClassVar[str] = "MipRayMarcher2"

    def forward(self, colors: Tensor, densities: Tensor, depths: Tensor):
        return march(colors, densities, depths)


class ImportanceRenderer(nn.Module):
    """Tri-grid sampling + decoder + :func:`render_trigrid`; no parameters."""

    official_class: ClassVar[str] = "ImportanceRenderer"

    def __init__(self):
        super().__init__()
        self.ray_marcher = MipRayMarcher2()

    @staticmethod
    def point_model(trigrid: Tensor, decoder: nn.Module, box_warp: float) -> Model:
        """coords (N, P, 3) → decoder output at the mean tri-grid feature (PanoHead's planes)."""
        return lambda coords: decoder(sample_trigrid(trigrid, coords, box_warp))

    def forward(self, trigrid: Tensor, decoder: nn.Module, origins: Tensor, dirs: Tensor,
                opts: RenderOptions, generator: torch.Generator | None = None,
                chunk: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """trigrid (N, 3, 32, D, H, W); origins, dirs (N, M, 3). See :func:`render_trigrid`."""
        return render_trigrid(self.point_model(trigrid, decoder, opts.box_warp), origins, dirs,
                              opts, generator, chunk)


class RaySampler(nn.Module):
    """Rays of camera matrices (:func:`sample_rays`); no parameters."""

    official_class: ClassVar[str] = "RaySampler"

    def forward(self, cam2world: Tensor, intrinsics: Tensor, resolution: int):
        return sample_rays(cam2world, intrinsics, resolution)
