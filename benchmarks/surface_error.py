"""The student's surface against the teacher's true one, in millimetres (synthetic teacher).

    .venv/bin/python benchmarks/surface_error.py [--checkpoint C] [--seeds 1000-1004]
        [--refit-sdf [--train-seeds 3000-3023] [--iterations 1000] [--fresh]]

The student's geometry is read at the synthetic teacher's TRUE surface points of ``--seeds``
(crossings found by bisection between uniform box points, as the occupancy term finds them;
hair points are those the teacher labels hair):

- ``|d|``: the student's distance estimate s/|∇s| there (0 on its own surface), mean and median,
  and its signed mean (positive: the student's surface lies inside the true one);
- ``true@st``: the true SDF at those points moved onto the student's zero set by three Newton
  steps (the other direction of the same error);
- ``|∇s|``: the student's gradient norm there (1 for a distance field), and the angle between its
  normal and the true one.

A quick check of the geometry (about 15 s), where the hair-volume benchmark takes minutes.

``--refit-sdf`` also refits a copy of the geometry trunk and SDF head (``--fresh``: re-initialised,
the residual at zero) directly to the teacher's TRUE signed distance (L1, targets clipped to
±2 cm) at uniform and near-surface points of ``--train-seeds`` (four latents a step, features
fixed) and reads it the same way. The student never sees the SDF in training (the occupancy term
sees its sign, the density term a function of it); the refit asks whether regressing distances
would place this trunk's surface better. Millimetres at 0.45 m per world unit
(io/strands.PANOHEAD_METERS_PER_UNIT).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time

import torch
from torch import nn

from panohair.eval.evaluate import load_student, parse_seeds
from panohair.io.strands import PANOHEAD_METERS_PER_UNIT
from panohair.teachers.synthetic.params import latent_from_seed
from panohair.teachers.synthetic.teacher import SyntheticTeacher
from panohair.train.trainer import box_points, near_surface_points, teacher_inside

MM = PANOHEAD_METERS_PER_UNIT * 1e3
LABEL_BETA = 0.01
"""β of the inside/outside labels (any β gives the same sign: the teacher's density is its exact
SDF through Eq. 1)."""
CLIP = 0.02 / PANOHEAD_METERS_PER_UNIT
"""The SDF targets' clip (2 cm in world units): far from the surface only the sign matters."""


def true_surface_points(teacher, z: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """(1, count, 3) points on the teacher's surface (bisected crossings, no scatter)."""
    box = box_points(1, 4 * count, generator, "cpu")
    inside = teacher_inside(teacher, z, box, LABEL_BETA)
    return near_surface_points(teacher, z, box, inside, count, LABEL_BETA, generator, sigma=0.0)


def surface_error(model, teacher, held: list[tuple]) -> dict[str, float]:
    """The error figures of the module docstring over the held-out seeds (tuples of latent,
    tri-grid, true surface points (1, M, 3), hair mask (1, M))."""
    d_all, t_all, g_all, a_all, h_all = [], [], [], [], []
    for z, trigrid, surf, hair in held:
        s, grad = model.sdf_and_normal(trigrid, surf)
        d_all.append((s / grad.norm(dim=-1).clamp_min(1e-9)).flatten())
        g_all.append(grad.norm(dim=-1).flatten())
        heads = teacher.heads(z)
        _, true_grad = heads.sdf_grad(surf)
        cos = torch.nn.functional.cosine_similarity(grad, true_grad, dim=-1).clamp(-1, 1)
        a_all.append(torch.rad2deg(torch.acos(cos)).flatten())
        x = surf
        for _ in range(3):
            s, grad = model.sdf_and_normal(trigrid, x)
            x = x - (s / (grad * grad).sum(-1).clamp_min(1e-12))[..., None] * grad
        with torch.no_grad():
            t_all.append(heads.sdf(x).flatten())
        h_all.append(hair.flatten())
    d, t = torch.cat(d_all) * MM, torch.cat(t_all) * MM
    g, a, h = torch.cat(g_all), torch.cat(a_all), torch.cat(h_all)
    out = {}
    for name, m in (("all", torch.ones_like(h)), ("hair", h)):
        out[name] = {
            "d_mean_mm": d[m].abs().mean().item(), "d_median_mm": d[m].abs().median().item(),
            "d_signed_mm": d[m].mean().item(), "true_at_student_mm": t[m].abs().mean().item(),
            "grad_median": g[m].median().item(), "normal_deg": a[m].mean().item(),
        }
    return out


def fit_sdf(model, teacher, seeds: list[int], iterations: int, fresh: bool, per_step: int = 4,
               points: int = 4096, lr: float = 1e-3, lr_end: float = 1e-4) -> tuple[nn.Module, float]:
    """A copy of ``model`` whose geometry trunk and SDF head are fitted to the true SDF."""
    refit = copy.deepcopy(model)
    if fresh:
        for layer in refit.mlp:
            if isinstance(layer, nn.Linear):
                layer.reset_parameters()
        nn.init.zeros_(refit.head_sdf.weight)
        nn.init.zeros_(refit.head_sdf.bias)
    params = list(refit.mlp.parameters()) + list(refit.head_sdf.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    g = torch.Generator().manual_seed(0)
    pool = []
    for seed in seeds:
        z = latent_from_seed(seed)
        with torch.no_grad():
            pool.append((z, teacher.trigrid(z)))
    t0 = time.perf_counter()
    for it in range(iterations):
        frac = it / max(iterations - 1, 1)
        for group in opt.param_groups:
            group["lr"] = lr_end + (lr - lr_end) * 0.5 * (1 + math.cos(math.pi * frac))
        loss = 0.0
        for i in torch.randperm(len(pool), generator=g)[:per_step].tolist():
            z, trigrid = pool[i]
            box = box_points(1, points, g, "cpu")
            inside = teacher_inside(teacher, z, box, LABEL_BETA)
            near = near_surface_points(teacher, z, box, inside, points, LABEL_BETA, g)
            x = torch.cat([box, near], dim=1)
            with torch.no_grad():
                target = teacher.heads(z).sdf(x).clamp(-CLIP, CLIP)
            loss = loss + (refit.sdf(trigrid, x) - target).abs().mean() / per_step
        opt.zero_grad()
        loss.backward()
        opt.step()
    return refit, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--refit-sdf", action="store_true", help="also refit the geometry to the true SDF")
    ap.add_argument("--train-seeds", default="3000-3023")
    ap.add_argument("--points", type=int, default=8192, help="true surface points per held-out seed")
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--fresh", action="store_true", help="refit from a re-initialised trunk")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.manual_seed(0)
    teacher = SyntheticTeacher()
    model, _ = load_student(args.checkpoint, "cpu")
    g = torch.Generator().manual_seed(123)
    held = []
    for seed in parse_seeds(args.seeds):
        z = latent_from_seed(seed)
        with torch.no_grad():
            trigrid = teacher.trigrid(z)
        surf = true_surface_points(teacher, z, args.points, g)
        held.append((z, trigrid, surf, teacher.heads(z).hair_label(surf) > 0.5))
    rows = {"student": surface_error(model, teacher, held)}
    print(f"seeds {args.seeds}, {args.points} true surface points each")
    if args.refit_sdf:
        refit, seconds = fit_sdf(model, teacher, parse_seeds(args.train_seeds), args.iterations, args.fresh)
        rows["refit"] = surface_error(refit, teacher, held)
        print(f"refit to the true SDF on {args.train_seeds} ({args.iterations} iterations, {seconds:.0f} s"
              f"{', fresh trunk' if args.fresh else ''})")
    print(f"{'':8s} {'points':6s} {'|d| mean':>9s} {'median':>7s} {'signed':>7s} {'true@st':>8s} "
          f"{'|∇s|':>6s} {'normal':>7s}")
    for name, row in rows.items():
        for part, r in row.items():
            print(f"{name:8s} {part:6s} {r['d_mean_mm']:7.2f}mm {r['d_median_mm']:5.2f}mm "
                  f"{r['d_signed_mm']:+5.2f}mm {r['true_at_student_mm']:6.2f}mm {r['grad_median']:6.2f} "
                  f"{r['normal_deg']:6.1f}°")
    if "refit" in rows:
        ratio = rows["refit"]["hair"]["d_mean_mm"] / rows["student"]["hair"]["d_mean_mm"]
        print(f"refit / student, hair |d| mean: {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
