"""The student's surface against the teacher's true one, in millimetres (synthetic teacher).

    .venv/bin/python benchmarks/surface_error.py [--checkpoint C] [--seeds 1000-1004]
        [--refit-sdf [--train-seeds 3000-3023] [--iterations 1000] [--fresh]] [--feature-rule]

The student's geometry is read at the synthetic teacher's TRUE surface points of ``--seeds``
(crossings found by bisection between uniform box points, as the occupancy term finds them;
hair points are those the teacher labels hair):

- ``|d|``: the student's distance estimate s/|∇s| there (0 on its own surface), mean and median,
  and its signed mean (positive: the student's surface lies inside the true one);
- ``true@st``: the true SDF at those points moved onto the student's zero set by three Newton
  steps (the other direction of the same error);
- ``|∇s|``: the student's gradient norm there (1 for a distance field), and the angle between its
  normal and the true one;
- ``L_tan*``: |o_true · n̂| of the teacher's TRUE orientations against the student's normals, the
  L_tan an exact orientation head would score on this surface (a floor for the eval's L_tan,
  whose target is 0.10; on hair points).

A quick check of the geometry (about 15 s), where the hair-volume benchmark takes minutes.

``--refit-sdf`` also refits a copy of the geometry trunk and SDF head (``--fresh``: re-initialised,
the residual at zero) directly to the teacher's TRUE signed distance (L1, targets clipped to
±2 cm) at uniform and near-surface points of ``--train-seeds`` (four latents a step, features
fixed) and reads it the same way. The student never sees the SDF in training (the occupancy term
sees its sign, the density term a function of it); the refit asks whether regressing distances
would place this trunk's surface better.

``--feature-rule`` asks what the features themselves say about the surface. At points scattered
±4.5 mm along the true normal from the true surface points, it compares with the true SDF (a) the
student's distance estimate s/|∇s| and (b) a fixed rule on the synthetic teacher's six tangent-plane
distances (teachers/synthetic/teacher.py ``hit_channel``, ×3 for the plane mean):
the candidate nearest zero among the lines that hit the head. The rule has nothing learned in it;
its error is what the features allow a decoder near the surface. Millimetres at 0.45 m per world unit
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
from panohair.eval.metrics import tangential_cosines
from panohair.io.strands import PANOHEAD_METERS_PER_UNIT
from panohair.teachers.synthetic.params import latent_from_seed
from panohair.student.trigrid import sample_trigrid
from panohair.teachers.synthetic.teacher import MISS_DISTANCE, SyntheticTeacher, hit_channel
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
    d_all, t_all, g_all, a_all, h_all, b_all = [], [], [], [], [], []
    for z, trigrid, surf, hair in held:
        s, grad = model.sdf_and_normal(trigrid, surf)
        d_all.append((s / grad.norm(dim=-1).clamp_min(1e-9)).flatten())
        g_all.append(grad.norm(dim=-1).flatten())
        heads = teacher.heads(z)
        _, true_grad = heads.sdf_grad(surf)
        cos = torch.nn.functional.cosine_similarity(grad, true_grad, dim=-1).clamp(-1, 1)
        a_all.append(torch.rad2deg(torch.acos(cos)).flatten())
        with torch.no_grad():
            o_true = heads.orientation(surf)
        cos_t, ok_t = tangential_cosines(o_true.reshape(-1, 3), grad.reshape(-1, 3))  # as the eval's L_tan
        b_all.append(torch.where(ok_t, cos_t.float(), torch.full_like(cos_t.float(), float("nan"))))
        x = surf
        for _ in range(3):
            s, grad = model.sdf_and_normal(trigrid, x)
            x = x - (s / (grad * grad).sum(-1).clamp_min(1e-12))[..., None] * grad
        with torch.no_grad():
            t_all.append(heads.sdf(x).flatten())
        h_all.append(hair.flatten())
    d, t = torch.cat(d_all) * MM, torch.cat(t_all) * MM
    g, a, h, b = torch.cat(g_all), torch.cat(a_all), torch.cat(h_all), torch.cat(b_all)
    out = {}
    for name, m in (("all", torch.ones_like(h)), ("hair", h)):
        out[name] = {
            "d_mean_mm": d[m].abs().mean().item(), "d_median_mm": d[m].abs().median().item(),
            "d_signed_mm": d[m].mean().item(), "true_at_student_mm": t[m].abs().mean().item(),
            "grad_median": g[m].median().item(), "normal_deg": a[m].mean().item(),
            "true_l_tan": b[m].nanmean().item(),
        }
    return out


FEATURE_RULE_SPREAD = 0.01
"""The near-surface points of ``--feature-rule`` lie up to this far (±4.5 mm) along the true normal."""


def nearest_tangent_plane(trigrid: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(1, M): the synthetic teacher's hit distance nearest zero at points (1, M, 3), over the six
    axis-aligned lines (three planes, two sides) that hit the head; MISS_DISTANCE where none does."""
    f = sample_trigrid(trigrid, points) * 3  # each plane's block, undone from the plane mean
    d = torch.stack([f[..., hit_channel(p, side)] for p in range(3) for side in range(2)], dim=-1)
    hits = d.abs() < MISS_DISTANCE * 0.99
    pick = torch.where(hits, d.abs(), torch.full_like(d, float("inf"))).argmin(-1, keepdim=True)
    nearest = d.gather(-1, pick)[..., 0]
    return torch.where(hits.any(-1), nearest, torch.full_like(nearest, MISS_DISTANCE))


def feature_rule_error(model, teacher, held: list[tuple], generator: torch.Generator) -> dict[str, dict]:
    """Mean |estimate − true SDF| (mm) and the share of points whose sign is right, for the
    student's s/|∇s| and :func:`nearest_tangent_plane`, all and hair points (module docstring)."""
    est = {"student": [], "feature rule": []}
    true_all, hair_all = [], []
    for z, trigrid, surf, hair in held:
        heads = teacher.heads(z)
        _, n = heads.sdf_grad(surf)
        n = torch.nn.functional.normalize(n, dim=-1)
        u = (torch.rand(surf.shape[:2], generator=generator) * 2 - 1) * FEATURE_RULE_SPREAD
        x = surf + u[..., None] * n
        with torch.no_grad():
            true_all.append(heads.sdf(x).flatten())
            est["feature rule"].append(nearest_tangent_plane(trigrid, x).flatten())
        s, grad = model.sdf_and_normal(trigrid, x)
        est["student"].append((s / grad.norm(dim=-1).clamp_min(1e-9)).flatten())
        hair_all.append(hair.flatten())
    true, hair = torch.cat(true_all), torch.cat(hair_all)
    out = {}
    for name, parts in est.items():
        e = torch.cat(parts)
        out[name] = {part: {"error_mm": ((e - true)[m].abs().mean() * MM).item(),
                            "sign_right": ((e > 0) == (true > 0))[m].float().mean().item()}
                     for part, m in (("all", torch.ones_like(hair)), ("hair", hair))}
    return out


def fit_sdf(model, teacher, seeds: list[int], iterations: int, fresh: bool, per_step: int = 4,
               points: int = 4096, lr: float = 1e-3, lr_end: float = 1e-4) -> tuple[nn.Module, float]:
    """A copy of ``model`` whose geometry trunk and SDF head are fitted to the true SDF."""
    refit = copy.deepcopy(model)
    if fresh:
        for layer in refit.mlp:
            if isinstance(layer, nn.Linear):
                layer.reset_parameters()
        refit.zero_sdf_residual()
    params = refit.sdf_parameters()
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
    ap.add_argument("--feature-rule", action="store_true",
                    help="also compare the student with a fixed rule on the teacher's features")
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
          f"{'|∇s|':>6s} {'normal':>7s} {'L_tan*':>7s}")
    for name, row in rows.items():
        for part, r in row.items():
            print(f"{name:8s} {part:6s} {r['d_mean_mm']:7.2f}mm {r['d_median_mm']:5.2f}mm "
                  f"{r['d_signed_mm']:+5.2f}mm {r['true_at_student_mm']:6.2f}mm {r['grad_median']:6.2f} "
                  f"{r['normal_deg']:6.1f}° " + (f"{r['true_l_tan']:7.3f}" if part == "hair" else f"{'':7s}"))
    if "refit" in rows:
        ratio = rows["refit"]["hair"]["d_mean_mm"] / rows["student"]["hair"]["d_mean_mm"]
        print(f"refit / student, hair |d| mean: {ratio:.2f}")
    if args.feature_rule:
        rule = feature_rule_error(model, teacher, held, g)
        rows["feature_rule"] = rule
        print(f"points up to ±{FEATURE_RULE_SPREAD * MM:.1f} mm along the true normal, estimate against the true SDF")
        for name, row in rule.items():
            for part, r in row.items():
                print(f"{name:12s} {part:6s} |error| {r['error_mm']:5.2f}mm  sign right {100 * r['sign_right']:5.1f} %")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
