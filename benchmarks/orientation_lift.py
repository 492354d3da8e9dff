"""The orientation lift at the hair surface: its accuracy and its time, against the student's own.

    .venv/bin/python benchmarks/orientation_lift.py [--seeds 1000-1009] [--views 9] [--resolution 512]
        [--checkpoint C]

Per seed, the extraction (:func:`panohair.extract.pipeline.extract_seed`, without the lift), then
the hair surface's orientations against the synthetic teacher's true ones at its vertices: the
student's (the baseline, in the same run), then the lifted ones from ``--views`` renders
(:mod:`panohair.extract.orientation_lift`), over all vertices and over those a view saw; the
share seen; the lift's seconds and seconds per view.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1009")
    ap.add_argument("--views", type=int, default=9)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--checkpoint", default=None)
    args = ap.parse_args()

    from panohair.config import HeadOptions
    from panohair.eval.evaluate import parse_seeds
    from panohair.eval.metrics import angle3d_per_point_deg
    from panohair.extract.pipeline import extract_seed, lift_hair_orientations, setup_extraction
    from panohair.teachers.synthetic.fields import SyntheticHeads

    if not 1 <= args.views <= 64:
        ap.error(f"--views {args.views}: need 1 to 64")
    setup = setup_extraction(HeadOptions(resolution=args.resolution, checkpoint=args.checkpoint))
    rows = []
    for seed in parse_seeds(args.seeds):
        ex, _ = extract_seed(setup, seed)
        with torch.no_grad():
            truth = SyntheticHeads.from_seed(seed).orientation(torch.from_numpy(ex.hair.vertices)[None])[0]
        before, _ = angle3d_per_point_deg(torch.from_numpy(ex.hair.orientation), truth)
        t0 = time.perf_counter()
        seen = torch.from_numpy(lift_hair_orientations(ex, setup.teacher, ex.z, args.views) > 0)
        seconds = time.perf_counter() - t0
        after, _ = angle3d_per_point_deg(torch.from_numpy(ex.hair.orientation), truth)
        row = {"seed": seed, "vertices": len(before), "student_deg": round(float(before.mean()), 2),
               "lifted_deg": round(float(after.mean()), 2), "seen": round(ex.head.stats["lift_seen"], 3),
               "student_at_seen_deg": round(float(before[seen].mean()), 2) if seen.any() else None,
               "lifted_at_seen_deg": round(float(after[seen].mean()), 2) if seen.any() else None,
               "lift_seconds": round(seconds, 2), "seconds_per_view": round(seconds / args.views, 2)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    mean = lambda k: float(np.mean([r[k] for r in rows if r[k] is not None]))
    print(f"orientation lift ({args.views} views, {len(rows)} seeds, {args.resolution}³): hair-surface vertices "
          f"against the true orientation {mean('student_deg'):.1f}° (the student's) → {mean('lifted_deg'):.1f}° "
          f"(lifted; ratio {mean('lifted_deg') / max(mean('student_deg'), 1e-9):.2f}); seen by a view "
          f"{100 * mean('seen'):.0f} %, where {mean('student_at_seen_deg'):.1f}° → {mean('lifted_at_seen_deg'):.1f}°; "
          f"median {np.median([r['lift_seconds'] for r in rows]):.1f} s per head "
          f"({np.median([r['seconds_per_view'] for r in rows]):.2f} s per view)")


if __name__ == "__main__":
    main()
