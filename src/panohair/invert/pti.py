"""Pivotal Tuning Inversion (Roich et al.) as PanoHair uses it to reach a photo's hairstyle.

Stage 1 finds the pivot: the latent whose render from the photo's camera matches the photo, by
Adam on L2 + λ_s·(1 − SSIM). SSIM is the structural term that needs no downloaded weights (an
LPIPS network would need them); it weighs local contrast and structure, so edges and the strand
texture count for more than flat colour. Renders are smooth in the latent but the silhouette is
not (a ray that misses has no gradient), so the search starts from the best of several random
latents rendered at a low resolution.

Stage 2 fine-tunes the generator around the pivot: the latent is frozen and the generator's
weights move, with a locality term that keeps them near the original (PTI's regulariser is a
distance between renders of random latents before and after; ours is an L2 on the change of the
weights, cheaper on a CPU).

Per teacher (an adapter each): the synthetic teacher's latent is z, optimised through its
25-number projection u, and its "weights" are :attr:`SyntheticTeacher.param_offset`, an offset
of every style parameter's quantile (teachers/synthetic/teacher.py); its renders use a soft
silhouette (:meth:`SyntheticTeacher.render_soft`). PanoHead's latent is W+ (one w per synthesis
layer, from the best start's mapping) and its weights are all of the generator's; afterwards the
start's z is pinned to the W+ pivot (:meth:`PanoHeadTeacher.pin`) so that the z-keyed pipeline
(tri-grid, extraction, previews) runs on it.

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
    lpips_weight: float = 1.0
    """Weight of LPIPS (only when weights are given: ``invert(..., lpips=...)``)."""
    prior_weight: float = 1e-3
    """Weight of ‖u‖²/P on the latent's projection u (keeps the quantiles away from 0 and 1,
    where Φ is flat and the gradient vanishes)."""
    locality_weight: float = 1.0
    """Weight of the locality term ‖Δθ‖² of stage 2."""
    panohead_latent_lr: float = 0.01
    """Stage 1 learning rate on PanoHead's W+ (PTI's)."""
    panohead_tune_lr: float = 3e-4
    """Stage 2 learning rate on PanoHead's weights (PTI's)."""
    seed: int = 0

    @classmethod
    def from_config(cls, cfg) -> InversionSettings:
        """The settings ``panohair invert`` runs with (an InvertConfig's budgets and seed)."""
        return cls(starts=cfg.starts, resolution=cfg.invert_resolution, latent_steps=cfg.latent_steps,
                   tune_steps=cfg.tune_steps, seed=cfg.seed)


@dataclass
class InversionResult:
    z: Tensor
    """(1, 512) the pivot."""
    tuned: dict[str, Tensor]
    """The fine-tuned generator weights (what is written as safetensors)."""
    latent: dict[str, Tensor] = field(default_factory=dict)
    """The pivot as written to latent.safetensors: z (synthetic), or ws (W+) and z (PanoHead)."""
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


def image_loss(render: Tensor, target: Tensor, ssim_weight: float, orientation_weight: float = 0.0,
               lpips=None, lpips_weight: float = 0.0) -> tuple[Tensor, Tensor, Tensor]:
    """(total, l2, 1 − ssim) of a render against the target, both (1, 3, S, S); the total adds
    ``orientation_weight`` × the coherence-weighted mean squared difference of the two images'
    :func:`orientation_field` (the strands' direction, which L2 and SSIM see only through the
    phase of their texture), and ``lpips_weight`` × LPIPS when a :class:`panohair.invert.lpips.LPIPS`
    is given."""
    l2 = F.mse_loss(render, target)
    structural = 1 - ssim(render, target)
    total = l2 + ssim_weight * structural
    if lpips is not None and lpips_weight > 0:
        total = total + lpips_weight * lpips(render, target)
    if orientation_weight > 0:
        v_r, _ = orientation_field(render)
        v_t, coherence = orientation_field(target)
        w = coherence.detach()
        total = total + orientation_weight * (w * ((v_r - v_t) ** 2).sum(1)).sum() / w.sum().clamp_min(1e-6)
    return total, l2, structural


class _SyntheticAdapter:
    """Stage variables of the synthetic teacher: the latent's projection u (1, P) and the
    generator's quantile offsets (P,)."""

    def __init__(self, teacher, s: InversionSettings):
        from panohair.teachers.synthetic.params import projection_matrix

        self.teacher, self.s = teacher, s
        teacher.param_offset = None
        # The synthetic z acts only through its projection u = z·Mᵀ (P = 25 numbers): Adam runs on
        # u (per-coordinate steps in z would be steps along arbitrary mixtures of the parameters)
        # and z = u·M is the pivot, the latent of least norm with that projection.
        self.basis = projection_matrix(teacher.device, torch.float32)
        self.latent_lr, self.tune_lr = s.latent_lr, s.tune_lr

    def render(self, var: Tensor, camera: Tensor, resolution: int) -> Tensor:
        z = var @ self.basis
        return self.teacher.render_soft(z, camera.expand(z.shape[0], -1), resolution)

    def start(self, z: Tensor) -> Tensor:
        return (z @ self.basis.t()).detach().clone().requires_grad_(True)

    def prior(self, var: Tensor) -> Tensor:
        return self.s.prior_weight * (var * var).mean()

    def begin_tuning(self) -> list[Tensor]:
        self.offset = torch.zeros(NUM_PARAMS, device=self.teacher.device, requires_grad=True)
        self.teacher.param_offset = self.offset
        return [self.offset]

    def locality(self) -> Tensor:
        return self.s.locality_weight * (self.offset * self.offset).sum()

    def finish(self, var: Tensor, z_start: Tensor) -> tuple[Tensor, dict[str, Tensor], dict[str, Tensor]]:
        """(pivot z for the pipeline, latent tensors to save, tuned weights to save)."""
        self.teacher.param_offset = self.offset.detach()
        z = (var @ self.basis).detach()
        return z, {"z": z.cpu()}, {"param_offset": self.teacher.param_offset.cpu()}


class _PanoHeadAdapter:
    """Stage variables of PanoHead: W+ (1, num_ws, w_dim), then every generator weight, with
    PTI's locality as an L2 on the change of the weights (per weight, averaged)."""

    def __init__(self, teacher, s: InversionSettings):
        self.teacher, self.s = teacher, s
        self.g = teacher.generator
        self.latent_lr, self.tune_lr = s.panohead_latent_lr, s.panohead_tune_lr
        self.z_start: Tensor | None = None

    def _camera(self, camera: Tensor) -> Tensor:
        cfg = self.teacher.config
        if cfg.camera_offset and self.z_start is not None:
            delta = self.g.delta_c(self.z_start, camera, cfg.truncation_psi, cfg.truncation_cutoff)
            camera = self.g.offset_cameras(camera, delta)
        return camera

    def render(self, var: Tensor, camera: Tensor, resolution: int) -> Tensor:
        cfg = self.teacher.config
        images = []
        for ws in var.split(1):
            out = self.g.synthesis(ws, self._camera(camera), cfg.neural_rendering_resolution, cfg.noise_mode,
                                   generator=self.teacher._rng(), chunk=cfg.chunk, force_fp32=cfg.force_fp32)
            images.append(((out["image"].float() + 1) / 2).clamp(0, 1))
        return F.interpolate(torch.cat(images), size=(resolution, resolution), mode="area")

    def start(self, z: Tensor) -> Tensor:
        self.z_start = z.detach()
        return self.teacher.ws(z).detach().clone().requires_grad_(True)

    def prior(self, var: Tensor) -> Tensor:
        return var.sum() * 0.0  # W+ is free, as in PTI

    def begin_tuning(self) -> list[Tensor]:
        self.params = [p for p in self.g.parameters() if p.dtype.is_floating_point]
        self.original = [p.detach().clone() for p in self.params]
        for p in self.params:
            p.requires_grad_(True)
        self.teacher.clear_cache()
        return self.params

    def locality(self) -> Tensor:
        total = sum(((p - p0) ** 2).mean() for p, p0 in zip(self.params, self.original))
        return self.s.locality_weight * total / len(self.params)

    def finish(self, var: Tensor, z_start: Tensor) -> tuple[Tensor, dict[str, Tensor], dict[str, Tensor]]:
        for p in self.params:
            p.requires_grad_(False)
        ws = var.detach()
        # The pipeline asks the teacher for latents z: the start's z names the pivot from now on.
        self.teacher.clear_cache()
        self.teacher.pin(z_start, ws)
        state = {k: v.detach().cpu().contiguous() for k, v in self.g.state_dict().items()}
        return z_start, {"ws": ws.cpu(), "z": z_start.cpu()}, state


def _adapter(teacher, s: InversionSettings):
    if hasattr(teacher, "param_offset"):
        return _SyntheticAdapter(teacher, s)
    if getattr(teacher, "name", "") == "panohead":
        return _PanoHeadAdapter(teacher, s)
    raise InputError(f"inversion of the {getattr(teacher, 'name', type(teacher).__name__)} teacher is not supported")


def invert(teacher, photo: Tensor, camera: Tensor, settings: InversionSettings | None = None,
           progress=None, lpips=None) -> InversionResult:
    """Invert ``photo`` (1, 3, S, S) seen from ``camera`` (1, 25) into ``teacher``.

    On return the teacher holds the fine-tuned weights and answers for the returned pivot z (so
    what follows — tri-grid, extraction, novel views — uses them). ``progress(stage, step, total,
    loss)`` is called every step.
    """
    s = InversionSettings() if settings is None else settings
    adapter = _adapter(teacher, s)
    device = teacher.device
    lpips = None if lpips is None else lpips.to(device)
    camera = camera.to(device)
    target = F.interpolate(photo.to(device), size=(s.resolution,) * 2, mode="area")
    small = F.interpolate(target, size=(s.search_resolution,) * 2, mode="area")
    g = torch.Generator().manual_seed(s.seed)
    history: dict[str, list[float]] = {k: [] for k in
                                       ("latent/total", "latent/l2", "latent/ssim", "tune/total", "tune/l2", "tune/ssim")}

    def loss_of(render: Tensor, goal: Tensor):
        # LPIPS needs 32 px at least: the low-resolution start search goes without it.
        use = lpips if min(goal.shape[-2:]) >= 32 else None
        return image_loss(render, goal, s.ssim_weight, s.orientation_weight, use, s.lpips_weight)

    # Start: the best of several random latents at a low resolution.
    with torch.no_grad():
        candidates = torch.randn(s.starts, teacher.z_dim, generator=g).to(device)
        scores = torch.stack([loss_of(adapter.render(adapter.start(c[None]).detach(), camera, s.search_resolution),
                                      small)[0] for c in candidates])
    best = int(scores.argmin())
    z_start = candidates[best:best + 1]
    var = adapter.start(z_start)

    def run_stage(name: str, steps: int, params: list[Tensor], lr: float, extra) -> None:
        opt = torch.optim.Adam(params, lr=lr)
        for step in range(steps):
            total, l2, st = loss_of(adapter.render(var, camera, s.resolution), target)
            loss = total + extra()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            for k, v in (("total", total), ("l2", l2), ("ssim", st)):
                history[f"{name}/{k}"].append(float(v.detach()))
            if progress is not None:
                progress(name, step + 1, steps, float(total.detach()))

    run_stage("latent", s.latent_steps, [var], adapter.latent_lr, lambda: adapter.prior(var))
    var = var.detach()
    run_stage("tune", s.tune_steps, adapter.begin_tuning(), adapter.tune_lr, adapter.locality)
    z, latent, tuned = adapter.finish(var, z_start)
    with torch.no_grad():
        recon = adapter.render(var, camera, s.resolution)
    return InversionResult(z=z, tuned=tuned, latent=latent, history=history, search_loss=float(scores[best]),
                           reconstruction=recon.cpu(), start_z=z_start.cpu())
