"""Inversion of one frontal render per seed: novel-view hair IoU and PSNR, Angle3D, time.

    .venv/bin/python benchmarks/inversion.py [--seeds 1000-1019] [--out out/bench_inversion]
        [--checkpoint C] [--photo-resolution 256]

Per seed the synthetic teacher renders the "photo" (frontal camera, 256²); `invert` (the command's
default settings) recovers a pivot latent and tuned generator from it alone. Then, at yaw 90° and
180° (views the photo never saw), at 256²:

* hair IoU: the tuned teacher's hair mask (> 0.5) against the true one;
* PSNR of the tuned teacher's image against the true image;
* Angle3D (degrees, sign-free) of the recovered orientations against the true field: the
  student's (over the tuned teacher's tri-grid, at its hair surface points) and, to separate the
  inversion's share, the tuned teacher's own exact orientation at the pixels both call hair.

Baseline in the same run: the same figures for the best random start (stage 1's initial latent,
before any optimisation). Per-seed results are saved in OUT/seeds/ (the inversion is skipped for a
seed already there, so a run can resume or be re-scored with another --checkpoint); OUT/inversion.json
and OUT/inversion.md hold the means.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

YAWS = (90.0, 180.0)


def _view(yaw_deg: float) -> torch.Tensor:
    from panohair.geometry.cameras import camera_vector, yaw_pitch_pose

    yaw = torch.tensor([math.radians(yaw_deg)])
    return camera_vector(yaw_pitch_pose(yaw, torch.zeros(1)))


def _render(teacher, z, cam, res):
    with torch.no_grad():
        return teacher.render(z, cam, res, gabor=False)


def score(true_teacher, tuned_teacher, z_true, z, model, res) -> dict:
    """Figures of latent z on tuned_teacher against z_true on true_teacher at the novel views."""
    from panohair.eval.evaluate import student_views
    from panohair.eval.metrics import angle3d_per_point_deg

    out = {"iou": [], "psnr": [], "angle3d_student": [], "angle3d_teacher": []}
    heads_true = true_teacher.heads(z_true)
    with torch.no_grad():
        trigrid = tuned_teacher.trigrid(z) if model is not None else None
    for yaw in YAWS:
        cam = _view(yaw)
        a, b = _render(true_teacher, z_true, cam, res), _render(tuned_teacher, z, cam, res)
        ma, mb = a.hair_mask[0, 0] > 0.5, b.hair_mask[0, 0] > 0.5
        out["iou"].append(float((ma & mb).sum() / (ma | mb).sum().clamp_min(1)))
        mse = float(((a.image - b.image) ** 2).mean())
        out["psnr"].append(10 * math.log10(1 / max(mse, 1e-12)))
        both = (ma & mb).reshape(-1)
        deg, ok = angle3d_per_point_deg(b.extras["orientation_true"][0][both], a.extras["orientation_true"][0][both])
        out["angle3d_teacher"].append(float(deg[ok].mean()) if ok.any() else math.nan)
        if model is not None:
            with torch.no_grad():
                sv = student_views(model, trigrid, cam, res)
                hair = (sv["hit"] & (sv["hair_prob"] > 0.5))[0]
                p = sv["points"][0][hair]
                deg, ok = angle3d_per_point_deg(sv["orientation"][0][hair], heads_true.orientation(p[None])[0])
            out["angle3d_student"].append(float(deg[ok].mean()) if ok.any() else math.nan)
    return {k: float(np.mean(v)) if v else math.nan for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1019")
    ap.add_argument("--out", default="out/bench_inversion")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--photo-resolution", type=int, default=256)
    ap.add_argument("--no-student", action="store_true", help="skip the student's Angle3D")
    args = ap.parse_args()

    from panohair.config import InvertConfig
    from panohair.eval.evaluate import load_student, parse_seeds
    from panohair.geometry.cameras import frontal_camera
    from panohair.invert.pti import InversionSettings, invert
    from panohair.io.atomic import ensure_dir, write_text
    from panohair.teachers.registry import seed_latent
    from panohair.teachers.synthetic.teacher import SyntheticTeacher

    defaults = InvertConfig()
    settings = InversionSettings.from_config(defaults)
    out = ensure_dir(Path(args.out))
    seeds_dir = ensure_dir(out / "seeds")
    model = None if args.no_student else load_student(args.checkpoint, "cpu")[0]
    truth = SyntheticTeacher()
    rows = []
    for seed in parse_seeds(args.seeds):
        z_true = seed_latent(truth, seed)
        saved = seeds_dir / f"{seed}.pt"
        if saved.exists():
            rec = torch.load(saved, weights_only=True)
        else:
            cam = frontal_camera(1)
            photo = _render(truth, z_true, cam, args.photo_resolution).image
            teacher = SyntheticTeacher()
            t0 = time.perf_counter()
            res = invert(teacher, photo, cam, settings)
            rec = {"z": res.z, "offset": teacher.param_offset, "start_z": res.start_z,
                   "seconds": torch.tensor(time.perf_counter() - t0)}
            torch.save(rec, saved)
        tuned, start = SyntheticTeacher(), SyntheticTeacher()
        tuned.param_offset = rec["offset"]
        row = {"seed": seed, "seconds": float(rec["seconds"]),
               **score(truth, tuned, z_true, rec["z"], model, 256),
               **{f"start_{k}": v for k, v in score(truth, start, z_true, rec["start_z"], None, 256).items()
                  if k in ("iou", "psnr", "angle3d_teacher")}}
        rows.append(row)
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    keys = [k for k in rows[0] if k != "seed"]
    mean = {k: float(np.nanmean([r[k] for r in rows])) for k in keys}
    share = float(np.mean([r["iou"] >= 0.85 for r in rows]))
    report = {"seeds": args.seeds, "settings": settings.__dict__, "checkpoint": args.checkpoint or "shipped",
              "mean": mean, "share_iou_at_least_0.85": share, "rows": rows}
    write_text(out / "inversion.json", json.dumps(report, indent=2) + "\n")
    md = ["| | hair IoU (yaw 90°, 180°) | PSNR (dB) | Angle3D student (°) | Angle3D tuned teacher (°) | s / inversion |",
          "|---|---|---|---|---|---|",
          (f"| inverted (PTI) | {mean['iou']:.3f} | {mean['psnr']:.2f} | {mean['angle3d_student']:.1f} | "
          f"{mean['angle3d_teacher']:.1f} | {mean['seconds']:.0f} |"),
          (f"| best random start (baseline) | {mean['start_iou']:.3f} | {mean['start_psnr']:.2f} | – | "
          f"{mean['start_angle3d_teacher']:.1f} | – |")]
    write_text(out / "inversion.md", "\n".join(md) + "\n")
    print("\n".join(md))
    print(f"seeds with IoU >= 0.85: {share:.0%}; IoU ratio inverted / start: {mean['iou'] / max(mean['start_iou'], 1e-9):.2f}")


if __name__ == "__main__":
    main()
