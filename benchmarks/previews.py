"""PNG previews: seconds for generate's seven contact sheets, and the splat against its baseline.

    .venv/bin/python benchmarks/previews.py [--seed 0] [--resolution 256] [--repeat 3]

The shipped student's head of ``--seed`` at 512³ and 10,000 strands (as ``make demo``), then:
``write_previews`` end to end (teacher renders included), and one view's splats — the head mesh
(its facing vertices and face centroids, 5 × 5 px footprints) and the strands (densified
polylines over the scalp mesh, 3 × 3 px), sampled as the previews sample them — by :func:`panohair.viewer.previews.splat_owners` against
the baseline measured in the same run: a z-buffer by ``np.minimum.at`` on depths and a second
pass that hands each pixel to a point at its minimum depth (the previews' first implementation,
kept here). Also printed: the share of pixels on which the two pick points of different colour
(ties within 1e-6 in depth, which the baseline breaks by the last point written).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def baseline_splat(points: np.ndarray, colours: np.ndarray, camera: torch.Tensor, resolution: int,
                   radius: int) -> np.ndarray:
    """The previous splat: np.minimum.at z-buffer, then a winner pass per footprint offset."""
    from panohair.geometry.projection import project_points

    s = resolution
    img = np.full((s * s, 3), 1.0, np.float32)
    uv, z = project_points(torch.as_tensor(points, dtype=torch.float32)[None], camera[None].float(), s)
    uv, z = uv[0].numpy(), z[0].numpy()
    px = np.floor(uv).astype(np.int64)
    ok = (z > 0) & np.all((px >= 0) & (px < s), axis=1)
    px, z, col = px[ok], z[ok], np.asarray(colours, np.float32)[ok]
    depth = np.full(s * s, np.inf, np.float64)
    owner = np.full(s * s, -1, np.int64)
    offsets = [(dx, dy) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
    for dx, dy in offsets:
        q = px + np.array([dx, dy])
        inside = np.all((q >= 0) & (q < s), axis=1)
        np.minimum.at(depth, q[inside, 1] * s + q[inside, 0], z[inside])
    for dx, dy in offsets:
        q = px + np.array([dx, dy])
        inside = np.all((q >= 0) & (q < s), axis=1)
        idx = np.nonzero(inside)[0]
        flat = q[inside, 1] * s + q[inside, 0]
        win = z[idx] <= depth[flat] + 1e-6
        owner[flat[win]] = idx[win]
    hit = owner >= 0
    img[hit] = col[owner[hit]]
    return img.reshape(s, s, 3)


def best_of(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from panohair.config import HeadOptions
    from panohair.extract.pipeline import extract_seed, setup_extraction
    from panohair.generate import write_previews
    from panohair.strands.pipeline import grow_from_extraction
    from panohair.viewer.previews import mesh_samples, preview_cameras, splat, strand_samples

    setup = setup_extraction(HeadOptions(resolution=512))
    ex, _ = extract_seed(setup, args.seed)
    grown = grow_from_extraction(ex, count=10_000, seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        whole, _ = best_of(lambda: write_previews(ex, grown, setup.teacher, setup.model, Path(tmp), args.resolution),
                           args.repeat)
    camera = preview_cameras(4)[1]
    s = args.resolution

    # the head and the strands as render_mesh and render_strands sample them (grey head)
    head_pts, facing, shade = mesh_samples(ex.head.vertices, ex.head.faces, camera)
    lit = np.repeat(0.8 * shade[:, None], 3, 1)
    head_col = np.concatenate([lit[facing], lit[ex.head.faces].mean(1)])
    strand_pts, strand_col = strand_samples(grown.points, camera, head=(ex.scalp.vertices, ex.scalp.faces))

    for name, p, c, radius in (("head mesh", head_pts, head_col, 2), ("strands", strand_pts, strand_col, 1)):
        ours_s, ours = best_of(lambda: splat(p, c, camera, s, radius), args.repeat)
        base_s, base = best_of(lambda: baseline_splat(p, c, camera, s, radius), args.repeat)
        differ = float(np.any(np.abs(ours - base) > 1e-6, -1).mean())
        print(f"splat of the {name} ({len(p):,} points, {2 * radius + 1}² px, {s}²): {ours_s:.3f} s against "
              f"{base_s:.3f} s for the baseline ({base_s / ours_s:.1f}x); pixels that differ {100 * differ:.2f} %")
    print(f"write_previews (7 sheets × 4 views at {s}², seed {args.seed}): {whole:.2f} s (best of {args.repeat})")


if __name__ == "__main__":
    main()
