"""The synthetic teacher's tri-grid: its texel lines marched by separable interpolation, against
the scattered trilinear lookup, in one run.

    .venv/bin/python benchmarks/teacher_trigrid.py [--seeds 1000-1004] [--repeats 2]

For each seed, the tri-grid (1, 3, 32, 3, 256, 256) with its 128³ SDF grid already cached (that
cost is the same for both paths and is reported apart, from the first call): the teacher as it
ships, whose lines are three 1-D interpolations of the SDF grid per plane
(``SyntheticTeacher._axis_line_samples``), and the baseline, the same teacher with every line
sample looked up by ``grid_sample`` (the path ``_trace`` keeps for camera rays). Prints the
median seconds of each, the ratio, and the largest difference between the two tri-grids.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _best(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()

    from panohair.eval.evaluate import parse_seeds
    from panohair.teachers.registry import make_teacher, seed_latent

    teacher = make_teacher("synthetic", None, device=torch.device("cpu"))
    scattered = make_teacher("synthetic", None, device=torch.device("cpu"))
    scattered._grids = teacher._grids  # one SDF grid cache for both
    scattered._axis_line_samples = lambda *a, **k: (None, None)  # _trace then looks each sample up

    build, fast, slow, diff = [], [], [], 0.0
    with torch.no_grad():
        for seed in parse_seeds(args.seeds):
            z = seed_latent(teacher, seed)
            t = time.perf_counter()
            teacher.sdf_grid(z)
            build.append(time.perf_counter() - t)
            a = teacher.trigrid(z)
            b = scattered.trigrid(z)
            diff = max(diff, float((a - b).abs().max()))
            fast.append(_best(lambda: teacher.trigrid(z), args.repeats))
            slow.append(_best(lambda: scattered.trigrid(z), args.repeats))
            print(f"seed {seed}: lines {fast[-1]:.3f} s, scattered {slow[-1]:.3f} s, SDF grid {build[-1]:.3f} s")
    f, s = float(np.median(fast)), float(np.median(slow))
    print(f"tri-grid with the SDF grid cached, median of {len(fast)} seeds: {f:.3f} s (lines) against "
          f"{s:.3f} s (scattered lookups), {s / f:.2f}x; the SDF grid itself {np.median(build):.3f} s per "
          f"latent; tri-grids differ by at most {diff:.1e}")


if __name__ == "__main__":
    main()
