"""Synthetic teacher: Gabor fidelity on the standard set and the cost of its outputs.

Gabor fidelity: on confident hair pixels (Gabor confidence above the threshold, Plücker weight
sin γ > 0.2), the π-ambiguous angle between the Gabor orientation of I⁺ and the true 2D orientation
(the exact 3D orientation of the visible surface, projected). Also the share of hair pixels above
the confidence threshold. Cost: seconds per 512² image (render + Gabor) and per tri-grid.

    .venv/bin/python benchmarks/teacher_fidelity.py [--seeds 1000-1099] [--views 5] [--resolution 512]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from panohair.geometry.cameras import standard_views
from panohair.geometry.projection import orientation_error
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD
from panohair.teachers.synthetic.params import latent_from_seed
from panohair.teachers.synthetic.teacher import SyntheticTeacher


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="1000-1099")
    ap.add_argument("--views", type=int, default=5)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    args = ap.parse_args()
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
            hair = r.hair_mask[0, 0] > 0.5
            sel = hair & (r.gabor.confidence[0] > CONFIDENCE_THRESHOLD) & (r.extras["theta_weight"][0] > 0.2)
            errors.append(orientation_error(r.gabor.theta[0][sel], r.extras["theta_true"][0][sel]))
            confident += int(sel.sum())
            hair_total += int(hair.sum())
        print(f"seed {seed}: {sum(e.numel() for e in errors)} confident hair pixels so far", flush=True)
    err = torch.rad2deg(torch.cat(errors))
    figures = {
        "seeds": args.seeds, "views": args.views, "resolution": args.resolution,
        "gabor_vs_true_median_deg": round(float(err.median()), 3),
        "gabor_vs_true_mean_deg": round(float(err.mean()), 3),
        "confident_hair_share": round(confident / max(hair_total, 1), 4),
        "confidence_threshold": CONFIDENCE_THRESHOLD,
        "seconds_per_image": round(sorted(render_s)[len(render_s) // 2], 3),
        "seconds_per_trigrid": round(sorted(trigrid_s)[len(trigrid_s) // 2], 3),
        "torch_threads": torch.get_num_threads(),
    }
    print(json.dumps(figures, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(figures, f, indent=2)


if __name__ == "__main__":
    main()
