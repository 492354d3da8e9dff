"""Synthetic teacher: Gabor fidelity on the standard set and the cost of its outputs.

Gabor fidelity: on confident hair pixels (Gabor confidence above the threshold, Plücker weight
sin γ > 0.2), the π-ambiguous angle between the Gabor orientation of I⁺ and the true 2D orientation
(the exact 3D orientation of the visible surface, projected). Also the share of hair pixels above
the confidence threshold. Cost: seconds per 512² image (render + Gabor) and per tri-grid.

    .venv/bin/python benchmarks/teacher_fidelity.py [--seeds 1000-1099] [--views 5] [--resolution 512]

On two cores the standard set takes about an hour; shard it over processes and merge:

    benchmarks/teacher_fidelity.py --seeds 1000-1049 --save a.npz &
    benchmarks/teacher_fidelity.py --seeds 1050-1099 --save b.npz
    benchmarks/teacher_fidelity.py --merge a.npz b.npz
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from panohair.eval.metrics import gabor_fidelity
from panohair.geometry.cameras import standard_views
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD
from panohair.teachers.synthetic.params import latent_from_seed
from panohair.teachers.synthetic.teacher import SyntheticTeacher


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1000-1099")
    ap.add_argument("--views", type=int, default=5)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    ap.add_argument("--save", default=None, help="write the raw per-pixel errors and timings (.npz)")
    ap.add_argument("--merge", nargs="+", default=None, help="combine --save files instead of running")
    args = ap.parse_args()
    if args.merge:
        parts = [np.load(f) for f in args.merge]
        report(np.concatenate([p["errors_deg"] for p in parts]), sum(int(p["confident"]) for p in parts),
               sum(int(p["hair"]) for p in parts), np.concatenate([p["render_s"] for p in parts]),
               np.concatenate([p["trigrid_s"] for p in parts]), "+".join(str(p["seeds"]) for p in parts),
               int(parts[0]["views"]), int(parts[0]["resolution"]), args.json)
        return
    lo, hi = (int(v) for v in args.seeds.split("-"))
    teacher = SyntheticTeacher()
    errors, confident, hair_total = [], 0, 0
    render_s, trigrid_s = [], []
    for seed in range(lo, hi + 1):
        z = latent_from_seed(seed)
        t = time.perf_counter()
        teacher.trigrid(z)
        trigrid_s.append(time.perf_counter() - t)  # includes building the cached SDF grid
        for c in standard_views(seed, args.views):
            t = time.perf_counter()
            r = teacher.render(z, c[None], args.resolution)
            render_s.append(time.perf_counter() - t)
            err, sel = gabor_fidelity(r.gabor.theta, r.gabor.confidence, r.extras["theta_true"],
                                      r.extras["theta_weight"], r.hair_mask[:, 0])
            errors.append(err)
            confident += int(sel.sum())
            hair_total += int((r.hair_mask > 0.5).sum())
        print(f"seed {seed}: {sum(e.numel() for e in errors)} confident hair pixels so far", flush=True)
    err = torch.cat(errors).numpy()
    if args.save:
        np.savez(args.save, errors_deg=err, confident=confident, hair=hair_total, render_s=np.array(render_s),
                 trigrid_s=np.array(trigrid_s), seeds=args.seeds, views=args.views, resolution=args.resolution)
    report(err, confident, hair_total, np.array(render_s), np.array(trigrid_s), args.seeds, args.views,
           args.resolution, args.json)


def report(err, confident, hair_total, render_s, trigrid_s, seeds, views, resolution, json_path) -> None:
    figures = {
        "seeds": seeds, "views": views, "resolution": resolution,
        "gabor_vs_true_median_deg": round(float(np.median(err)), 3),
        "gabor_vs_true_mean_deg": round(float(np.mean(err)), 3),
        "confident_hair_share": round(confident / max(hair_total, 1), 4),
        "confidence_threshold": CONFIDENCE_THRESHOLD,
        "seconds_per_image": round(float(np.median(render_s)), 3),
        "seconds_per_trigrid": round(float(np.median(trigrid_s)), 3),
        "torch_threads": torch.get_num_threads(),
    }
    print(json.dumps(figures, indent=2))
    if json_path:
        with open(json_path, "w") as f:
            json.dump(figures, f, indent=2)


if __name__ == "__main__":
    main()
