"""Distillation training: a fresh latent every step, k overlapping views, the paper's losses.

One step (per process):
1. z ~ N(0, I) and k cameras overlapping the first by > 70 % (geometry/cameras.py), drawn from a
   generator seeded by (seed, rank, step): resuming needs no RNG state and ranks never collide.
2. Teacher: tri-grid T_f, I⁺, I_M and the Gabor map I_O (+ confidence) of each view, resampled to
   the student's resolution (images by area, angles as doubled-angle vectors).
3. Student: a full render of the first view (Eq. 1 + Eq. 3, PanoHead's stratified + importance
   sampling), surface points ^0x_S by the first sign change, and at those points the hair label,
   the orientation and the SDF gradient. The paper's L_proj only needs the other k − 1 views as
   targets (^0x_S projected into them), so the student does not render them: the teacher's own
   depth maps say which of those points each view sees. This makes a step about 1.6× cheaper than
   rendering all k views, at the same supervision of the orientations.
4. Loss (train/losses.py): λ1·δ(t)·density L1 + λ2·image MSE + λ3·hair BCE + λ4·L_tan + λ5·L_proj
   (+ our eikonal term and our occupancy term, the latter also × δ(t)). Under torchrun the gradients are all-reduced (averaged) before the Adam step.

Checkpoints (safetensors + JSON, atomic) every ``checkpoint_every`` steps hold the student, the
optimiser and the step; ``--resume`` continues bit-exactly (tests/train/test_trainer.py).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, fields
from pathlib import Path

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor

from panohair.config import TrainConfig
from panohair.devices import resolve_device
from panohair.errors import InputError, require
from panohair.geometry.cameras import sample_overlapping_views
from panohair.geometry.projection import resample_orientation
from panohair.io.atomic import atomic_path, ensure_dir
from panohair.io.checkpoints import (
    load_checkpoint,
    load_state_strict,
    optimizer_state_from_tensors,
    optimizer_state_to_tensors,
    save_checkpoint,
)
from panohair.io.plots import line_plot
from panohair.progress import progress_bar
from panohair.render.rays import camera_rays
from panohair.render.surface import first_sign_change
from panohair.render.volume import render_rays
from panohair.student.model import Student, StudentConfig
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD
from panohair.train.losses import (
    LossWeights,
    density_l1,
    eikonal_loss,
    hair_bce,
    image_mse,
    normal_loss,
    occupancy_bce,
    projection_loss,
    tangential_loss,
    total_loss,
    weighted_terms,
)

CHECKPOINT_NAME = "checkpoint"
VISIBILITY_TOLERANCE = 0.03
"""How far (world units) behind a view's visible surface a point may lie and still count as seen:
the student's surface is compared with the teacher's depth, so this also absorbs their gap
(occluders in a head are several centimetres thick)."""


def step_generator(seed: int, rank: int, step: int) -> torch.Generator:
    """The generator of one step of one process: a pure function of (seed, rank, step)."""
    return torch.Generator().manual_seed(((seed * 1_000_003 + rank) * 1_000_033 + step) % (2**63 - 1))


def teacher_targets(teacher, z: Tensor, cameras: Tensor, resolution: int, size: int) -> dict[str, Tensor]:
    """Supervision of the k views of each latent, at the student's resolution ``size``.

    z: (B, 512); cameras: (B·k, 25), k consecutive views per latent. Returns image (B·k, 3, s, s),
    hair (B·k, s, s), gabor_theta and gabor_weight (B·k, s, s) (weight: hair × [confidence above
    the threshold], resampled as doubled-angle vectors, so it also falls where angles disagree),
    and, when the teacher reports its depth, depth (B·k, s, s): the farthest first-hit distance
    within each student pixel (+inf where any ray missed), a permissive visibility bound.
    """
    k = cameras.shape[0] // z.shape[0]
    zk = z.repeat_interleave(k, 0)
    with torch.no_grad():
        r = teacher.render(zk, cameras, resolution, gabor=True)
        hair = r.hair_mask[:, 0]
        weight = hair * (r.gabor.confidence > CONFIDENCE_THRESHOLD)
        theta, strength = resample_orientation(r.gabor.theta, size, weight=weight)
        out = {
            "image": F.interpolate(r.image, size=(size, size), mode="area"),
            "hair": F.interpolate(hair[:, None], size=(size, size), mode="area")[:, 0],
            "gabor_theta": theta,
            "gabor_weight": strength,
        }
        if "depth" in r.extras and "hit" in r.extras:
            depth = r.extras["depth"][:, 0]
            hit = r.extras["hit"].reshape(depth.shape)
            depth = torch.where(hit, depth, torch.full_like(depth, float("inf")))
            out["depth"] = F.adaptive_max_pool2d(depth[:, None], size)[:, 0]
        return out


WARMUP_LATENT_EVERY = 8
"""Warm-up steps that share one latent draw (and its tri-grid)."""
OCCUPANCY_BOX = 0.5
"""Half-size of the cube (world units) the occupancy term draws its uniform points from: the
region that holds the teacher's head and hair (PanoHead's [−0.5, 0.5]³ box)."""
OCCUPANCY_POINTS = 8192
"""Points per latent for the occupancy term: this many uniform in the box, as many from the
student's ray samples (which lie where its surface is, or should move to)."""


NEAR_SURFACE_SIGMA = 0.005
"""Spread (world units) of the occupancy term's points around the teacher's surface."""
NEAR_SURFACE_BISECTIONS = 8
"""Bisections of a crossing segment (box points are ≈ 4 cm apart, the nearest of the candidates
up to ≈ 10 cm): the crossing is found to ≲ 0.3 mm."""
NEAR_SURFACE_CANDIDATES = 4096
"""Outside points among which each inside point's nearest one is sought."""


@torch.no_grad()
def teacher_inside(teacher, z: Tensor, points: Tensor, beta: float) -> Tensor:
    """(B, M) bool: the teacher's density at world points (B, M, 3) is above its surface density."""
    return teacher.density(z, points, beta=beta) > teacher.surface_density(beta)


@torch.no_grad()
def near_surface_points(teacher, z: Tensor, points: Tensor, inside: Tensor, count: int, beta: float,
                        generator: torch.Generator, sigma: float = NEAR_SURFACE_SIGMA) -> Tensor:
    """(B, count, 3) points scattered by N(0, σ²) around the teacher's surface, for any teacher.

    points (B, M, 3) with the teacher's labels inside (B, M) bool (the uniform box points the
    step draws anyway): ``count`` inside points, drawn at random, are each paired with their
    nearest outside point; the segment between them crosses the surface, and bisecting it
    against the teacher's labels finds a crossing. Uniform points alone put few samples where
    the surface is decided (a head fills ≈ 5 % of the box), so the occupancy term places the
    surface only to about the box points' spacing. A latent whose points are all inside or all
    outside keeps its uniform points (cycled when there are fewer than ``count``).
    """
    n_lat = points.shape[0]
    lo = points.new_empty(n_lat, count, 3)
    hi = lo.clone()
    found = torch.zeros(n_lat, dtype=torch.bool, device=points.device)
    for b in range(n_lat):  # per latent (B is 1–4), not per point
        ins, outs = points[b][inside[b]], points[b][~inside[b]]
        if len(ins) == 0 or len(outs) == 0:
            lo[b] = hi[b] = points[b, torch.arange(count, device=points.device) % points.shape[1]]
            continue
        a = ins[torch.randint(0, len(ins), (count,), generator=generator).to(points.device)]
        cand = outs[torch.randint(0, len(outs), (min(NEAR_SURFACE_CANDIDATES, len(outs)),),
                                  generator=generator).to(points.device)]
        lo[b], hi[b] = a, cand[torch.cdist(a, cand).argmin(1)]
        found[b] = True
    for _ in range(NEAR_SURFACE_BISECTIONS):
        mid = 0.5 * (lo + hi)
        m_in = teacher_inside(teacher, z, mid, beta)[..., None]
        lo, hi = torch.where(m_in, mid, lo), torch.where(m_in, hi, mid)
    noise = torch.randn(n_lat, count, 3, generator=generator).to(points.device) * sigma
    surface = torch.where(found[:, None, None], 0.5 * (lo + hi), lo)
    return surface + noise * found[:, None, None]


def _require_same_student(path: Path, saved: dict, mine: dict, free: tuple[str, ...] = ()) -> None:
    """InputError naming each student setting where the checkpoint at ``path`` differs from this
    run's, as the option that sets it (a resumed or initialised run takes the student's shape from
    its options, not from the checkpoint, so the message says what to pass); settings in ``free``
    may differ."""
    options = {f.name for f in fields(TrainConfig)}  # the student settings a train option sets
    diff = [k for k in mine if k not in free and saved.get(k) != mine[k]]
    if diff:
        said = ", ".join(f"{'--' + k.replace('_', '-') if k in options else 'student ' + k} {saved.get(k)} "
                         f"(this run {mine[k]})" for k in diff)
        raise InputError(f"{path}: the student configuration differs from this run's: it has {said}")


def phase_learning_rate(step: int, cfg: TrainConfig) -> float:
    """The learning rate of optimisation step ``step`` (0-based): ``cfg.lr`` throughout, or with
    ``cfg.lr_end`` a half-cosine from ``lr`` at the first step of the step's phase (the warm-up
    [0, warmup_steps) or the distillation [warmup_steps, steps)) to ``lr_end`` at its last. A
    function of the step alone, so a resumed run follows the same schedule."""
    if cfg.lr_end is None:
        return cfg.lr
    start, end = (0, cfg.warmup_steps) if step < cfg.warmup_steps else (cfg.warmup_steps, cfg.steps)
    span = max(end - start - 1, 1)
    frac = min(max((step - start) / span, 0.0), 1.0)
    return cfg.lr_end + (cfg.lr - cfg.lr_end) * 0.5 * (1.0 + math.cos(math.pi * frac))


def _occupancy_at(model: Student, teacher, z: Tensor, trigrid: Tensor, points: Tensor, beta: float,
                  near_surface: int = 0, generator: torch.Generator | None = None,
                  extra: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
    """Occupancy BCE against the teacher's inside/outside at uniform world points (B, M, 3), at
    ``near_surface`` more points per latent around the teacher's surface (:func:`near_surface_points`,
    found from the uniform points' labels) and at ``extra`` points (B, E, 3) (the rays' samples,
    which cluster and so are no help in finding the surface). Returns the BCE and the
    near-surface points (B, near_surface, 3) (None when there are none)."""
    inside = teacher_inside(teacher, z, points, beta)
    parts, labels = [points], [inside]
    near = None
    if near_surface > 0:
        near = near_surface_points(teacher, z, points, inside, near_surface, beta, generator)
        parts.append(near)
    if extra is not None:
        parts.append(extra)
    for more in parts[1:]:
        labels.append(teacher_inside(teacher, z, more, beta))
    bce = occupancy_bce(model.sdf(trigrid, torch.cat(parts, dim=1)), torch.cat(labels, dim=1).float())
    return bce, near


NORMAL_STEP = 1e-3
"""Central-difference step of :func:`teacher_normals` (world units: 0.45 mm)."""
NORMAL_BETA = 0.05
"""The Eq. 1 β at which :func:`teacher_normals` reads an SDF teacher's density: wide enough that
σ keeps float32 precision 0.015 inside the surface (3 σ of the near-surface scatter), where
1 − ½·e^(s/β) rounds to 1 at the student's β ≈ 10⁻³. Only the direction of ∇σ is used, which
does not depend on β for such a teacher; PanoHead ignores it."""


@torch.no_grad()
def teacher_normals(teacher, z: Tensor, points: Tensor, step: float = NORMAL_STEP) -> tuple[Tensor, Tensor]:
    """The teacher's outward surface normals (B, M, 3) at world points (B, M, 3), for any teacher:
    −∇σ by central differences of its density (which rises inward), normalised; and (B, M) bool,
    False where that gradient vanishes (far from a surface, or deep inside) and the normal is
    meaningless (those rows are zero)."""
    b, m, _ = points.shape
    e = torch.eye(3, dtype=points.dtype, device=points.device) * step
    shifted = torch.cat([points + e[i] for i in range(3)] + [points - e[i] for i in range(3)], dim=1)
    sigma = teacher.density(z, shifted, beta=NORMAL_BETA).reshape(b, 6, m)
    grad = -(sigma[:, :3] - sigma[:, 3:]).transpose(1, 2) / (2 * step)  # (B, M, 3), outward
    norm = torch.linalg.vector_norm(grad, dim=-1)
    ok = norm > 1e-6 * norm.amax(dim=1, keepdim=True).clamp_min(1e-30)  # relative, per latent
    return torch.where(ok[..., None], grad / norm.clamp_min(1e-30)[..., None], torch.zeros_like(grad)), ok


def box_points(n_lat: int, count: int, generator: torch.Generator, device) -> Tensor:
    """(n_lat, count, 3) points uniform in the occupancy term's cube [−OCCUPANCY_BOX, OCCUPANCY_BOX]³."""
    return (torch.rand(n_lat, count, 3, generator=generator) * 2 - 1).to(device) * OCCUPANCY_BOX


def occupancy_term(model: Student, teacher, z: Tensor, trigrid: Tensor, origins: Tensor, dirs: Tensor,
                   out, beta: float, generator: torch.Generator, near_surface: int = 0) -> Tensor:
    """The occupancy BCE (train/losses.py) at uniform box points, a random subset of the
    rendered rays' samples and ``near_surface`` points around the teacher's surface.
    origins, dirs: (B, R, 3); out: the student's RenderOutput."""
    n_lat = z.shape[0]
    box = box_points(n_lat, OCCUPANCY_POINTS, generator, trigrid.device)
    ts = out.t_samples.detach().reshape(n_lat, -1)
    pick = torch.randint(0, ts.shape[1], (n_lat, OCCUPANCY_POINTS), generator=generator).to(trigrid.device)
    ray = (pick // out.t_samples.shape[-1])[..., None].expand(-1, -1, 3)
    on_rays = origins.gather(1, ray) + ts.gather(1, pick)[..., None] * dirs.gather(1, ray)
    return _occupancy_at(model, teacher, z, trigrid, box, beta, near_surface, generator, extra=on_rays)[0]


WARMUP_EIKONAL_POINTS = 4096
"""Box points per latent at which the warm-up's eikonal term holds |∇s| near 1."""


def warmup_terms(model: Student, teacher, z: Tensor, trigrid: Tensor, generator: torch.Generator,
                 near_surface: int = 0, normal: bool = False) -> tuple[dict[str, Tensor], dict]:
    """A geometry warm-up step: the occupancy term at uniform box points, and the eikonal term at
    some of them; with ``normal`` also the normal term (train/losses.py :func:`normal_loss`) at the
    near-surface points, against :func:`teacher_normals`; nothing rendered.

    The paper's density term already supervises the SDF at 3D points; what it cannot do is reach a
    surface many β away (train/losses.py LossWeights). A few thousand such steps (≈ 0.5 s each
    on 2 CPU cores, against ≈ 5 s for a rendered step) put the student's surface onto the
    teacher's before the image, label and orientation terms start, which all read the student's
    surface points. The eikonal term is needed here: the sign alone rewards an ever steeper SDF
    (measured: |∇s| ≈ 12 at the surface after 3000 occupancy-only steps), and the distillation's
    own eikonal term then flattened it so hard that 25 steps took the occupancy IoU from 0.95 to
    0.69.
    """
    beta = float(model.sdf2dens.beta.detach())
    points = box_points(z.shape[0], 2 * OCCUPANCY_POINTS, generator, trigrid.device)
    occupancy, near = _occupancy_at(model, teacher, z, trigrid, points, beta, near_surface, generator)
    terms = {"occupancy": occupancy}
    _, grad = model.sdf_and_normal(trigrid, points[:, :WARMUP_EIKONAL_POINTS], create_graph=True)
    terms["eikonal"] = eikonal_loss(grad.reshape(-1, 3))
    if normal and near is not None:
        target, ok = teacher_normals(teacher, z, near)
        _, grad_near = model.sdf_and_normal(trigrid, near, create_graph=True)
        terms["normal"] = normal_loss(grad_near.reshape(-1, 3), target.reshape(-1, 3), ok.reshape(-1).float())
    return terms, {"beta": beta}


def distillation_terms(model: Student, teacher, z: Tensor, trigrid: Tensor, cameras: Tensor,
                       targets: dict[str, Tensor], cfg: TrainConfig, generator: torch.Generator) -> tuple[dict[str, Tensor], dict]:
    """The loss terms of one step. trigrid: (B, 3, 32, D, H, W); cameras (B·k, 25), k views per
    latent with the rendered (first) view first; targets from :func:`teacher_targets`.

    With ``cfg.attributes_only`` the geometry is frozen (the trainer gives only
    :meth:`Student.appearance_parameters` to the optimiser): the render then carries gradients to
    the colour head alone, and the terms are the image MSE and those of the label and orientation
    heads (hair, tangential, projection)."""
    n_lat, s = z.shape[0], cfg.student_resolution
    geometry = not cfg.attributes_only
    k = cameras.shape[0] // n_lat
    first = torch.arange(n_lat, device=cameras.device) * k  # index of each latent's first view
    origins, dirs = camera_rays(cameras[first], s)
    out = render_rays(model.field(trigrid), origins, dirs, n_coarse=cfg.coarse_samples,
                      n_fine=cfg.fine_samples, generator=generator, activation=model.sdf2dens)
    background = getattr(teacher, "background", 0.0)
    rgb = out.values["rgb"] + (1 - out.opacity[..., None]) * background
    image = rgb.transpose(1, 2).reshape(n_lat, 3, s, s)

    # Surface points: first sign change of the sampled SDF, differentiable through the crossing.
    t_hit, hit = first_sign_change(out.raw, out.t_samples)
    # Labels, orientations and normals are read at the surface points found; the points themselves
    # are held fixed there, so that the orientation and label losses (λ3..λ5 = 10) cannot move the
    # geometry: it learns from the density, image and eikonal terms.
    x_s = (origins + t_hit[..., None] * dirs).detach()
    _, grad_s = model.sdf_and_normal(trigrid, x_s, create_graph=geometry)
    hair_at_s, orientation = model.hair_and_orientation(trigrid, x_s, normal=grad_s)  # the attribute trunk only
    hair_prob = torch.where(hit, hair_at_s, torch.zeros_like(hair_at_s))
    hair_target = targets["hair"][first].reshape(n_lat, -1)

    terms: dict[str, Tensor] = {}
    beta = model.sdf2dens.beta.detach()
    if geometry:
        with torch.no_grad():
            mids = origins[:, :, None] + out.t[..., None] * dirs[:, :, None]
            teacher_density = teacher.density(z, mids.reshape(n_lat, -1, 3), beta=float(beta))
        terms["density"] = density_l1(out.density.reshape(n_lat, -1), teacher_density)
        if cfg.occupancy > 0:
            terms["occupancy"] = occupancy_term(model, teacher, z, trigrid, origins, dirs, out, float(beta),
                                                generator, cfg.near_surface)
    terms["image"] = image_mse(image, targets["image"][first])
    # Labels are learnt where the student has a surface; the silhouette itself is the image and
    # density terms' job (a missed pixel has no label to correct).
    terms["hair"] = hair_bce(hair_prob, hair_target, valid=hit.float())
    hair_weight = (hair_target * hit).detach()
    # The normal in L_tan is held fixed too: L_tan turns the orientations toward the tangent plane.
    if cfg.tangential:
        terms["tangential"] = tangential_loss(orientation.reshape(-1, 3), grad_s.detach().reshape(-1, 3),
                                              hair_weight.reshape(-1))
    if geometry:
        terms["eikonal"] = eikonal_loss(grad_s.reshape(-1, 3), hit.reshape(-1).float())

    # Visibility: view 0's points are its own first hits; the other views use the teacher's depth
    # (a teacher without depth maps gives no occlusion test there).
    own_depth = torch.where(hit, t_hit, torch.full_like(t_hit, float("inf"))).detach().reshape(n_lat, s, s)
    if "depth" in targets:
        depth = targets["depth"].clone()
    else:
        depth = torch.full((cameras.shape[0], s, s), float("inf"), device=own_depth.device)
    depth[first] = own_depth
    proj, stats = [], {}
    for b in range(n_lat):
        v0 = b * k
        sel = hit[b]
        loss_b, st = projection_loss(
            x_s[b][sel], orientation[b][sel], cameras[v0: v0 + k],
            targets["gabor_theta"][v0: v0 + k], targets["gabor_weight"][v0: v0 + k],
            visible_depth=depth[v0: v0 + k], depth_tolerance=VISIBILITY_TOLERANCE,
            single_view=cfg.single_view, point_weight=hair_target[b][sel],
        )
        proj.append(loss_b)
        stats = st
    terms["projection"] = torch.stack(proj).mean()
    info = {"beta": float(beta), "hit_share": float(hit.float().mean()),
            "projection_valid": [int(v) for v in stats.get("valid", [])],
            "student_image": image.detach(),
            "student_hair": hair_prob.detach().reshape(n_lat, 1, s, s)}
    return terms, info


class Trainer:
    """Single-process or torchrun training of a student on a teacher."""

    def __init__(self, cfg: TrainConfig, teacher=None):
        require(cfg.steps >= 1, f"steps {cfg.steps} must be at least 1")
        require(1 <= cfg.views <= 8, f"views {cfg.views} is out of range [1, 8]")
        require(16 <= cfg.student_resolution <= 256, f"student resolution {cfg.student_resolution} is out of range [16, 256]")
        require(64 <= cfg.teacher_resolution <= 1024, f"teacher resolution {cfg.teacher_resolution} is out of range [64, 1024]")
        require(cfg.checkpoint_every >= 1, "checkpoint_every must be at least 1")
        require(cfg.steps_per_latent >= 1, f"steps_per_latent {cfg.steps_per_latent} must be at least 1")
        require(cfg.lr > 0 and math.isfinite(cfg.lr), f"--lr {cfg.lr} must be a positive number")
        require(cfg.lr_end is None or (cfg.lr_end > 0 and math.isfinite(cfg.lr_end)),
                f"--lr-end {cfg.lr_end} must be a positive number")
        require(0 <= cfg.near_surface <= OCCUPANCY_POINTS,
                f"--near-surface {cfg.near_surface} is out of range [0, {OCCUPANCY_POINTS}]")
        for flag, weight in (("--eikonal", cfg.eikonal), ("--occupancy", cfg.occupancy), ("--normal", cfg.normal),
                             ("--tangential-weight", cfg.tangential_weight)):
            require(weight >= 0 and math.isfinite(weight), f"{flag} {weight} must be a finite weight ≥ 0")
        require(cfg.normal == 0 or cfg.near_surface > 0, "--normal needs near-surface points (--near-surface > 0)")
        require(cfg.normal == 0 or cfg.warmup_steps > 0,
                "--normal acts in the geometry warm-up only, and this run has none; pass --warmup-steps > 0")
        require(not (cfg.attributes_only and cfg.warmup_steps > 0),
                "--attributes-only trains no geometry, so it has no warm-up; pass --warmup-steps 0")
        self.cfg = cfg
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.owns_process_group = self.world > 1 and not dist.is_initialized()
        if self.owns_process_group:
            dist.init_process_group("nccl" if cfg.device.startswith("cuda") else "gloo")
        device = cfg.device
        if device.startswith("cuda") and self.world > 1:
            device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
        self.device = resolve_device(device)
        if teacher is None:
            from panohair.teachers.registry import make_teacher

            teacher = make_teacher(cfg.teacher, cfg.teacher_checkpoint, cfg.segmenter, cfg.hair_class, self.device)
        self.teacher = teacher
        with torch.random.fork_rng(devices=[]):  # the initial weights depend on the seed only
            torch.manual_seed(cfg.seed)
            self.model = Student(StudentConfig(hidden=cfg.hidden, sdf_experts=cfg.sdf_experts,
                                               feature_scale=getattr(teacher, "feature_scale", 1.0),
                                               tangent_orientation=cfg.tangent_orientation)).to(self.device)
        if cfg.attributes_only:
            trained = set(map(id, self.model.appearance_parameters()))
            for p in self.model.parameters():
                p.requires_grad_(id(p) in trained)
        self.optimizer = torch.optim.Adam([p for p in self.model.parameters() if p.requires_grad], lr=cfg.lr)
        self.weights = LossWeights(density_decay_end=cfg.density_decay_end, eikonal=cfg.eikonal,
                                   occupancy=cfg.occupancy, normal=cfg.normal,
                                   tangential=cfg.tangential_weight if cfg.tangential else 0.0)
        self.step = 0
        self.out = ensure_dir(cfg.out) if self.rank == 0 else Path(cfg.out)
        self.history: list[dict] = []
        self.skipped = 0
        """Steps whose loss or gradients were not finite (their update is skipped)."""
        if cfg.resume:
            self.load(self.out / CHECKPOINT_NAME)
        elif cfg.init is not None:
            self.init_weights(Path(cfg.init))

    # ---------------------------------------------------------------- checkpoints
    def state(self) -> tuple[dict[str, Tensor], dict]:
        tensors = {f"student.{k}": v for k, v in self.model.state_dict().items()}
        opt_tensors, opt_meta = optimizer_state_to_tensors(self.optimizer)
        tensors.update(opt_tensors)
        meta = {"kind": "panohair-student-training", "step": self.step, "student": self.model.config_dict(),
                "optimizer": opt_meta, "train": {k: str(v) for k, v in asdict(self.cfg).items()},
                "teacher": getattr(self.teacher, "name", "unknown"), "history": self.history,
                "skipped": self.skipped}
        return tensors, meta

    def save(self) -> None:
        if self.rank == 0:
            tensors, meta = self.state()
            save_checkpoint(self.out / CHECKPOINT_NAME, tensors, meta)

    def init_weights(self, path: Path) -> None:
        """The student's weights from a student checkpoint (``--init``); nothing else is taken."""
        from panohair.eval.evaluate import load_student

        source, _ = load_student(path, self.device)
        # the tangent plane changes no weights: a fine-tune may switch it on (or off)
        _require_same_student(path, source.config_dict(), self.model.config_dict(), free=("tangent_orientation",))
        self.model.load_state_dict(source.state_dict())

    def load(self, path: Path) -> None:
        tensors, meta = load_checkpoint(path, device=self.device)
        if meta.get("kind") != "panohair-student-training":
            raise InputError(f"{path} is not a panohair training checkpoint")
        if meta.get("train", {}).get("attributes_only", "False") != str(self.cfg.attributes_only):
            raise InputError(f"{path}: --attributes-only differs from the run it resumes (its optimiser "
                             "holds other parameters); start a new run with --init instead")
        _require_same_student(path, Student.from_config_dict(meta["student"]).config_dict(), self.model.config_dict())
        load_state_strict(self.model, tensors, prefix="student.", source=str(path))
        optimizer_state_from_tensors(self.optimizer, tensors, meta["optimizer"])
        self.step = int(meta["step"])
        self._set_learning_rate()  # this run's --lr/--lr-end win over the saved ones
        self.history = list(meta.get("history", []))
        self.skipped = int(meta.get("skipped", 0))

    # ---------------------------------------------------------------- training
    def backward(self, batch_step: int | None = None) -> tuple[Tensor, dict[str, Tensor], dict]:
        """Loss and gradients of one step (all-reduced to their mean under torchrun).

        ``batch_step`` draws that step's batch instead of the current one (tests use it to repeat
        one batch). Returns (loss, terms, info); the gradients are left in the parameters.
        """
        cfg = self.cfg
        g = step_generator(cfg.seed, self.rank, self.step if batch_step is None else batch_step)
        if self.step < cfg.warmup_steps:
            z, trigrid = self._warmup_latents(self.step if batch_step is None else batch_step)
            terms, info = warmup_terms(self.model, self.teacher, z, trigrid, g, cfg.near_surface,
                                       normal=cfg.normal > 0)
            loss = total_loss(terms, self.weights, self.step)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self._all_reduce()
            return loss.detach(), terms, info
        z, cameras, trigrid, targets = self._distillation_batch(self.step if batch_step is None else batch_step, g)
        terms, info = distillation_terms(self.model, self.teacher, z, trigrid, cameras, targets, cfg, g)
        loss = total_loss(terms, self.weights, self.step)
        first = torch.arange(z.shape[0], device=cameras.device) * cfg.views
        info["teacher_image"] = targets["image"][first]
        info["teacher_hair"] = targets["hair"][first][:, None]
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self._all_reduce()
        return loss.detach(), terms, info

    def _warmup_latents(self, step: int) -> tuple[Tensor, Tensor]:
        """The latents and tri-grids of a warm-up step: a fresh draw every WARMUP_LATENT_EVERY
        steps (a tri-grid costs ≈ 1.7 s on one core, the step itself ≈ 0.1 s), drawn from the
        generator of the block's first step, so resuming anywhere gives the same ones."""
        block = step // WARMUP_LATENT_EVERY
        cached = getattr(self, "_warmup_cache", None)
        if cached is None or cached[0] != block:
            g = step_generator(self.cfg.seed, self.rank, block * WARMUP_LATENT_EVERY)
            z = torch.randn(self.cfg.latents_per_step, 512, generator=g).to(self.device)
            with torch.no_grad():
                cached = (block, z, self.teacher.trigrid(z))
            self._warmup_cache = cached
        return cached[1], cached[2]

    def _distillation_batch(self, step: int, g: torch.Generator) -> tuple[Tensor, Tensor, Tensor, dict[str, Tensor]]:
        """Latents (B, 512), cameras (B·k, 25), tri-grids and teacher targets of a distillation step.

        Steps come in blocks of ``steps_per_latent``: the block's first step draws the latents and
        views from its own generator ``g`` (with 1, every step: the paper's schedule), the others
        reuse them (recomputed from that step's generator after a resume, so resuming anywhere
        gives the same batches) and rotate each latent's views so that step j of the block renders
        view j mod k.
        """
        cfg = self.cfg
        turn = (step - cfg.warmup_steps) % cfg.steps_per_latent
        block = step - turn
        cached = getattr(self, "_batch_cache", None)
        if cached is None or cached[0] != block:
            source = g if turn == 0 else step_generator(cfg.seed, self.rank, block)
            z = torch.randn(cfg.latents_per_step, 512, generator=source).to(self.device)
            cameras = torch.cat([sample_overlapping_views(cfg.views, source) for _ in range(cfg.latents_per_step)]).to(self.device)
            with torch.no_grad():
                trigrid = self.teacher.trigrid(z)
            targets = teacher_targets(self.teacher, z, cameras, cfg.teacher_resolution, cfg.student_resolution)
            cached = (block, z, cameras, trigrid, targets)
            self._batch_cache = cached if cfg.steps_per_latent > 1 else None
        _, z, cameras, trigrid, targets = cached
        j = turn % cfg.views
        if j:
            k = cfg.views
            local = torch.tensor([j] + [i for i in range(k) if i != j])
            order = (torch.arange(z.shape[0])[:, None] * k + local).reshape(-1).to(cameras.device)
            cameras = cameras[order]
            targets = {key: value[order] for key, value in targets.items()}
        return z, cameras, trigrid, targets

    def _all_reduce(self) -> None:
        if self.world > 1:
            # Averaging by hand (rather than DistributedDataParallel's hooks) keeps the double
            # backward through the SDF gradient (L_tan, eikonal) out of DDP's bucketing.
            for p in self.model.parameters():
                if not p.requires_grad:
                    continue
                if p.grad is None:
                    p.grad = torch.zeros_like(p)
                dist.all_reduce(p.grad)
                p.grad /= self.world

    def _set_learning_rate(self) -> float:
        """Put the current step's :func:`phase_learning_rate` into the optimiser; returns it."""
        lr = phase_learning_rate(self.step, self.cfg)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr

    def train_step(self, batch_step: int | None = None) -> dict[str, float]:
        """One optimisation step; returns the logged scalars."""
        if self.step == self.cfg.warmup_steps > 0 and batch_step is None:
            # Adam's second moments from the warm-up describe the small occupancy gradients; the
            # distillation's are orders of magnitude larger, and with the old moments its first
            # steps were up to √(1/(1−β2)) ≈ 30× the learning rate: 25 such steps took the
            # student's occupancy IoU from 0.95 to 0.62. A fresh optimiser state starts the
            # distillation at the learning rate's step size.
            self.optimizer.state.clear()
        lr = self._set_learning_rate()
        loss, terms, info = self.backward(batch_step)
        finite = bool(torch.isfinite(loss)) and all(
            bool(torch.isfinite(p.grad).all()) for p in self.model.parameters() if p.grad is not None)
        if finite:
            self.optimizer.step()
        else:  # one bad batch must not poison the weights; the step counts, the update is skipped
            self.skipped += 1
        self.step += 1
        row = {"step": self.step, "loss": float(loss) if finite else -1.0, "skipped": self.skipped, "lr": lr}
        if finite:
            row.update({f"loss/{k}": float(v.detach()) for k, v in weighted_terms(terms, self.weights, self.step - 1).items()})
            row.update({f"raw/{k}": float(v.detach()) for k, v in terms.items()})
        row.update({k: info[k] for k in ("beta", "hit_share") if k in info})
        self.last_info = info
        return row

    def image_grid(self) -> Tensor | None:
        """(3, 2s, 2s) grid of the last step's first view: teacher I⁺ | student render over
        teacher hair mask | student hair probability at its surface points."""
        info = self.last_info
        if "student_image" not in info:  # a warm-up step renders nothing
            return None
        grey = lambda m: m[0].expand(3, -1, -1)
        top = torch.cat([info["teacher_image"][0], info["student_image"][0]], dim=-1)
        bottom = torch.cat([grey(info["teacher_hair"]), grey(info["student_hair"])], dim=-1)
        return torch.cat([top, bottom], dim=-2).clamp(0, 1).cpu()

    def run(self) -> list[dict]:
        cfg = self.cfg
        writer = None
        if self.rank == 0:
            try:
                from torch.utils.tensorboard import SummaryWriter

                writer = SummaryWriter(str(self.out / "tensorboard"), purge_step=self.step or None)
            except ImportError:  # tensorboard is optional at run time; the CSV log always exists
                writer = None
        t0 = time.perf_counter()
        with progress_bar() as bar:
            task = bar.add_task("training", total=cfg.steps, completed=self.step, status="")
            while self.step < cfg.steps:
                row = self.train_step()
                bar.update(task, completed=self.step, status=f"loss {row['loss']:.4f}")
                if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                    row["seconds"] = round(time.perf_counter() - t0, 3)
                    self.history.append(row)
                    if writer is not None:
                        for key, value in row.items():
                            if key != "step":
                                writer.add_scalar(key, value, self.step)
                grid = None
                if writer is not None and (self.step % cfg.image_every == 0 or self.step == cfg.steps):
                    grid = self.image_grid()
                if grid is not None:
                    writer.add_image("first view: teacher | student (top), hair masks (bottom)",
                                     grid, self.step)
                if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps:
                    self.save()
        if writer is not None:
            writer.close()
        if self.rank == 0:
            self.write_log()
        return self.history

    def write_log(self) -> None:
        if not self.history:
            return
        keys = sorted({k for row in self.history for k in row}, key=lambda k: (k != "step", k))
        with atomic_path(self.out / "losses.csv") as tmp, open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.history)
        steps = [row["step"] for row in self.history]
        curves = {k: (steps, [row.get(k, math.nan) for row in self.history])
                  for k in keys if k == "loss" or k.startswith("loss/")}
        line_plot(self.out / "loss_curve.png", curves, title=f"training loss (weighted terms), {self.out}")


def student_checkpoint_info(meta: dict, note: str, student: dict | None = None,
                            last_logged: dict | None = None) -> dict:
    """The metadata of a student-only checkpoint derived from a training or student checkpoint's
    ``meta``: its configuration (``student`` overrides it, for a changed shape), step, teacher and
    training options carried over, ``note`` saying how it was made, ``last_logged`` the training
    row that describes these weights (None for weights no run produced as they are)."""
    return {"kind": "panohair-student", "student": meta["student"] if student is None else student,
            "step": meta.get("step"), "teacher": meta.get("teacher"), "train": meta.get("train"),
            "note": note, "last_logged": last_logged}


def export_student(training_checkpoint: Path, out: Path, note: str = "") -> Path:
    """A student-only checkpoint (weights + configuration + where it came from, no optimiser) from
    a training checkpoint: what ships in panohair/assets and what ``--checkpoint`` accepts."""
    tensors, meta = load_checkpoint(training_checkpoint)
    if meta.get("kind") != "panohair-student-training":
        raise InputError(f"{training_checkpoint} is not a panohair training checkpoint")
    student = {k: v for k, v in tensors.items() if k.startswith("student.")}
    history = meta.get("history", [])
    info = student_checkpoint_info(meta, note, last_logged=history[-1] if history else None)
    return save_checkpoint(out, student, info)


def leave_process_group() -> None:
    """Every rank leaves the default process group together. A rank that destroys it, or exits,
    while another is still in it can abort gloo ("terminate called without an active exception"),
    and rank 0's exit takes the group's store with it. On the success path only: the barrier waits
    for every rank."""
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def run(cfg: TrainConfig) -> None:
    """``panohair train``."""
    trainer = Trainer(cfg)
    history = trainer.run()
    if trainer.owns_process_group:
        leave_process_group()
    if trainer.rank == 0 and history:
        print(json.dumps({"step": trainer.step, "loss": history[-1]["loss"],
                          "checkpoint": str(trainer.out / (CHECKPOINT_NAME + ".safetensors"))}))
