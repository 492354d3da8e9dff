"""Pivotal Tuning Inversion (Roich et al.) as PanoHair uses it to reach a photo's hairstyle.

Stage 1 finds the pivot: the latent whose render from the photo's camera matches the photo, by
Adam on L2 + λ_s·(1 − SSIM). SSIM is the structural term that needs no downloaded weights (an
LPIPS network would need them); it weighs local contrast and structure, so edges and the strand
texture count for more than flat colour. Renders are smooth in the latent but the silhouette is
not (a ray that misses has no gradient), so the search starts from the best of several random
latents rendered at a low resolution.

Stage 2 fine-tunes the generator around the pivot: the latent is frozen and the generator's
weights move, with a locality term that keeps them near the original (PTI's regulariser, here an
L2 on the change, since the synthetic generator has few weights). For the synthetic teacher the
weights are :attr:`SyntheticTeacher.param_offset`, a per-parameter offset of the quantiles
(teachers/synthetic/teacher.py).

Tensors: images (1, 3, S, S) in [0, 1]; cameras (1, 25); latents (1, 512).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.errors import InputError
from panohair.teachers.synthetic.params import NUM_PARAMS

__all__ = ["InversionResult", "InversionSettings", "invert", "ssim"]


@dataclass
class InversionSettings:
    """Stage budgets and loss weights (the defaults are the figures' settings, README)."""

    starts: int = 24
    """Random latents rendered at ``search_resolution`` to pick stage 1's start."""
    search_resolution: int = 64
    resolution: int = 128
    """Render size of both stages (the photo is resized to it)."""
    latent_steps: int = 80
    latent_lr: float = 0.05
    tune_steps: int = 40
    tune_lr: float = 0.002
    ssim_weight: float = 0.5
    """λ_s of the structural term."""
    orientation_weight: float = 0.5
    """λ_o of the orientation term (:func:`image_loss`)."""
    prior_weight: float = 1e-3
    """Weight of ‖u‖²/P on the latent's projection u (keeps the quantiles away from 0 and 1,
    where Φ is flat and the gradient vanishes)."""
    locality_weight: float = 1.0
    """Weight of the locality term ‖Δθ‖² of stage 2."""
    seed: int = 0


@dataclass
class InversionResult:
    z: Tensor
    """(1, 512) the pivot."""
    tuned: dict[str, Tensor]
    """The fine-tuned generator weights (what is written as safetensors)."""
    history: dict[str, list[float]] = field(default_factory=dict)
    """Per-step losses: latent/total, latent/l2, latent/ssim, tune/total, tune/l2, tune/ssim."""
    search_loss: float = math.nan
    start_z: Tensor | None = None
    """(1, 512) the best random start (stage 1's initial latent): the baseline of the figures."""
    reconstruction: Tensor | None = None
    """(1, 3, S, S) the final render from the photo's camera."""


def _gaussian_window(size: int = 11, sigma: float = 1.5) -> Tensor:
    x = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-(x * x) / (2 * sigma * sigma))
    g = g / g.sum()
    return (g[:, None] * g[None, :])[None, None]


def ssim(a: Tensor, b: Tensor, size: int = 11) -> Tensor:
    """Mean SSIM (Wang et al. 2004, Gaussian window σ = 1.5, images in [0, 1]) of a and b
    (N, C, H, W); a scalar in [−1, 1], 1 for equal images."""
    if a.shape != b.shape or a.ndim != 4:
        raise ValueError(f"ssim needs two equal (N, C, H, W) shapes, got {tuple(a.shape)} and {tuple(b.shape)}")
    c = a.shape[1]
    w = _gaussian_window(size).to(a).expand(c, 1, size, size)
    blur = lambda x: F.conv2d(x, w, groups=c)
    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a ** 2
    var_b = blur(b * b) - mu_b ** 2
    cov = blur(a * b) - mu_a * mu_b
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))
    return s.mean()


ORIENTATION_BINS = 12


def orientation_field(image: Tensor) -> tuple[Tensor, Tensor]:
    """A differentiable 2D orientation field of images (N, 3, S, S): the doubled-angle vector
    Σ_k E_k (cos 2θ_k, sin 2θ_k) / Σ_k E_k (N, 2, S, S) of the Gabor energies E_k = |F_k| over
    12 orientations (the filters of supervision/gabor.py, on its DoG-filtered grey image), and
    its length (N, S, S), the coherence: 1 where one orientation dominates, 0 where none does.
    (The supervision's own map takes an arg-max, which has no gradient.)"""
    from panohair.supervision.gabor import (
        KERNEL_SIZE,
        difference_of_gaussians,
        gabor_kernels,
        to_grey,
    )

    grey = to_grey(image)
    dog = difference_of_gaussians(grey - grey.mean(dim=(2, 3), keepdim=True))
    kernels = gabor_kernels(ORIENTATION_BINS, dtype=dog.dtype, device=dog.device)
    energy = F.conv2d(F.pad(dog, (KERNEL_SIZE // 2,) * 4, mode="replicate"), kernels).abs()
    theta = torch.arange(ORIENTATION_BINS, device=dog.device, dtype=dog.dtype) * (math.pi / ORIENTATION_BINS)
    basis = torch.stack([torch.cos(2 * theta), torch.sin(2 * theta)])  # (2, K)
    v = torch.einsum("ck,nkhw->nchw", basis, energy) / (energy.sum(1, keepdim=True) + 1e-6)
    return v, v.norm(dim=1)


def image_loss(render: Tensor, target: Tensor, ssim_weight: float,
               orientation_weight: float = 0.0) -> tuple[Tensor, Tensor, Tensor]:
    """(total, l2, 1 − ssim) of a render against the target, both (1, 3, S, S); the total adds
    ``orientation_weight`` × the coherence-weighted mean squared difference of the two images'
    :func:`orientation_field` (the strands' direction, which L2 and SSIM see only through the
    phase of their texture)."""
    l2 = F.mse_loss(render, target)
    structural = 1 - ssim(render, target)
    total = l2 + ssim_weight * structural
    if orientation_weight > 0:
        v_r, _ = orientation_field(render)
        v_t, coherence = orientation_field(target)
        w = coherence.detach()
        total = total + orientation_weight * (w * ((v_r - v_t) ** 2).sum(1)).sum() / w.sum().clamp_min(1e-6)
    return total, l2, structural


def _check_teacher(teacher) -> None:
    if not hasattr(teacher, "param_offset"):
        raise InputError(
            f"inversion of the {getattr(teacher, 'name', type(teacher).__name__)} teacher is not supported yet: "
            "only the synthetic teacher can be inverted in this version")


def _render(teacher, z: Tensor, camera: Tensor, resolution: int) -> Tensor:
    return teacher.render_soft(z, camera.expand(z.shape[0], -1), resolution)


def _basis(device) -> Tensor:
    """(P, 512) the synthetic map's projection M (orthonormal rows): z = u·M has projection u."""
    from panohair.teachers.synthetic.params import projection_matrix

    return projection_matrix(device, torch.float32)


def invert(teacher, photo: Tensor, camera: Tensor, settings: InversionSettings | None = None,
           progress=None) -> InversionResult:
    """Invert ``photo`` (1, 3, S, S) seen from ``camera`` (1, 25) into ``teacher``.

    On return the teacher holds the fine-tuned weights (so what follows — tri-grid, extraction,
    novel views — uses them). ``progress(stage, step, total, losses)`` is called every step.
    """
    _check_teacher(teacher)
    s = InversionSettings() if settings is None else settings
    device = teacher.device
    camera = camera.to(device)
    target = F.interpolate(photo.to(device), size=(s.resolution,) * 2, mode="area")
    small = F.interpolate(target, size=(s.search_resolution,) * 2, mode="area")
    teacher.param_offset = None
    g = torch.Generator().manual_seed(s.seed)
    history: dict[str, list[float]] = {k: [] for k in
                                       ("latent/total", "latent/l2", "latent/ssim", "tune/total", "tune/l2", "tune/ssim")}

    # Start: the best of several random latents at a low resolution (one batched render).
    with torch.no_grad():
        candidates = torch.randn(s.starts, 512, generator=g).to(device)
        renders = torch.cat([_render(teacher, c[None], camera, s.search_resolution) for c in candidates])
        scores = torch.stack([image_loss(r[None], small, s.ssim_weight, s.orientation_weight)[0] for r in renders])
    best = int(scores.argmin())
    # The synthetic z acts only through its projection u = z·Mᵀ (P = 25 numbers): Adam runs on u
    # (per-coordinate steps in z would be steps along arbitrary mixtures of the parameters) and
    # z = u·M is the pivot, the latent of minimum norm with that projection.
    basis = _basis(device)
    u = (candidates[best:best + 1] @ basis.t()).clone().requires_grad_(True)

    opt = torch.optim.Adam([u], lr=s.latent_lr)
    for step in range(s.latent_steps):
        total, l2, st = image_loss(_render(teacher, u @ basis, camera, s.resolution), target, s.ssim_weight,
                                   s.orientation_weight)
        loss = total + s.prior_weight * (u * u).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        for k, v in (("latent/total", total), ("latent/l2", l2), ("latent/ssim", st)):
            history[k].append(float(v.detach()))
        if progress is not None:
            progress("latent", step + 1, s.latent_steps, float(total.detach()))
    z = (u @ basis).detach()

    offset = torch.zeros(NUM_PARAMS, device=device, requires_grad=True)
    teacher.param_offset = offset
    opt = torch.optim.Adam([offset], lr=s.tune_lr)
    for step in range(s.tune_steps):
        total, l2, st = image_loss(_render(teacher, z, camera, s.resolution), target, s.ssim_weight,
                                   s.orientation_weight)
        loss = total + s.locality_weight * (offset * offset).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        for k, v in (("tune/total", total), ("tune/l2", l2), ("tune/ssim", st)):
            history[k].append(float(v.detach()))
        if progress is not None:
            progress("tune", step + 1, s.tune_steps, float(total.detach()))
    teacher.param_offset = offset.detach()
    with torch.no_grad():
        recon = _render(teacher, z, camera, s.resolution)
    return InversionResult(z=z, tuned={"param_offset": teacher.param_offset.cpu()}, history=history,
                           search_loss=float(scores[best]), reconstruction=recon.cpu(),
                           start_z=candidates[best:best + 1].cpu())
