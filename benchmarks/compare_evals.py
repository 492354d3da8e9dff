"""Two students' ``panohair eval`` reports, seed by seed: the pooled figures of each over the seeds
both evaluated, on how many of those seeds B is better than A per metric, and the per-seed target
counts the README quotes (IoU ≥ 0.90, L_tan ≤ 0.10, Angle3D ≤ 15°, Chamfer ≤ 0.005).

    .venv/bin/python benchmarks/compare_evals.py --a docs/eval/tenth/seeds_*.json \\
        --b docs/eval/eleventh/seeds_*.json

Each side takes any number of metrics.json files over disjoint seeds (shards, as ``eval --merge``
takes them).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from panohair.eval.evaluate import pooled_figures

# metric: True when lower is better
LOWER_IS_BETTER = {"iou": False, "l_proj": True, "l_tan": True, "angle3d": True, "chamfer": True}
TARGETS = {"iou": (0.90, False), "l_tan": (0.10, True), "angle3d": (15.0, True), "chamfer": (0.005, True)}


def rows_of(paths: list[str]) -> dict[int, dict]:
    rows: dict[int, dict] = {}
    for p in paths:
        try:
            per_seed_rows = json.loads(Path(p).read_text())["per_seed"]
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
            sys.exit(f"compare_evals: {p} is not a readable eval metrics.json ({exc.__class__.__name__})")
        for r in per_seed_rows:
            if r["seed"] in rows:
                sys.exit(f"compare_evals: seed {r['seed']} appears twice (in {p})")
            rows[r["seed"]] = r
    return rows


def per_seed(rows: list[dict], key: str) -> np.ndarray:
    """One figure of each seed: its row pooled alone (eval's own definition of every metric)."""
    return np.array([pooled_figures([r]).to_dict()[key] for r in rows])


def summary(rows: list[dict]) -> dict:
    out = {"figures": pooled_figures(rows).to_dict()}
    for key, (threshold, lower) in TARGETS.items():
        values = per_seed(rows, key)
        out[f"{key}_target_seeds"] = int((values <= threshold).sum() if lower else (values >= threshold).sum())
    out["angle3d_median"] = float(np.median(per_seed(rows, "angle3d")))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--a", nargs="+", required=True, help="metrics.json files of student A")
    ap.add_argument("--b", nargs="+", required=True, help="metrics.json files of student B")
    args = ap.parse_args()
    a, b = rows_of(args.a), rows_of(args.b)
    seeds = sorted(set(a) & set(b))
    if not seeds:
        sys.exit("compare_evals: the two sides share no seed")
    ra, rb = [a[s] for s in seeds], [b[s] for s in seeds]
    sa, sb = summary(ra), summary(rb)
    wins = {}
    for key, lower in LOWER_IS_BETTER.items():
        va, vb = per_seed(ra, key), per_seed(rb, key)
        wins[key] = int((vb < va).sum() if lower else (vb > va).sum())
    print(f"{len(seeds)} seeds ({seeds[0]}–{seeds[-1]})")
    print(f"{'':10s} {'IoU':>7s} {'L_proj':>7s} {'L_tan':>7s} {'Angle3D':>8s} {'Chamfer':>8s}")
    for name, s in (("A", sa), ("B", sb)):
        f = s["figures"]
        print(f"{name:10s} {f['iou']:7.3f} {f['l_proj']:7.3f} {f['l_tan']:7.3f} {f['angle3d']:7.1f}° {f['chamfer']:8.4f}")
    print(f"{'B better':10s} " + " ".join(f"{wins[k]:>{w}d}" for k, w in zip(LOWER_IS_BETTER, (7, 7, 7, 8, 8))))
    for name, s in (("A", sa), ("B", sb)):
        print(f"{name}: per seed IoU ≥ 0.90 on {s['iou_target_seeds']}, L_tan ≤ 0.10 on {s['l_tan_target_seeds']}, "
              f"Angle3D ≤ 15° on {s['angle3d_target_seeds']} (median {s['angle3d_median']:.1f}°), "
              f"Chamfer ≤ 0.005 on {s['chamfer_target_seeds']} of {len(seeds)}")


if __name__ == "__main__":
    main()
