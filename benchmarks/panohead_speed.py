"""Speed and memory of the pure-PyTorch PanoHead generator at full size (random weights).

Prints seconds per tri-grid (mapping + 256² backbone), per 512² image (the whole G(z, c):
mapping, backbone, 64² volume rendering with 48 + 48 samples, background, raw ToRGB, 8× SR) and
the parts of an image, with the process's peak resident memory (resource.getrusage) after each
stage and, on CUDA, the peak allocated GPU memory. The first call of each stage is a warm-up
unless --repeats is 1 (then the single timed call includes warm-up costs).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/panohead_speed.py [--device cpu] [--repeats 1]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import torch

from panohair.geometry.cameras import frontal_camera
from panohair.teachers.panohead.generator import (
    RELEASE_INIT_KWARGS,
    PanoHeadGenerator,
    random_init_,
)


def _peak_rss_mib() -> float:
    # ru_maxrss is KiB on Linux, bytes on macOS.
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024 * 1024 if sys.platform == "darwin" else 1024)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, repeats: int, device: torch.device) -> tuple[float, object]:
    out = None
    if repeats > 1:
        out = fn()  # warm-up
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn()
    _sync(device)
    return (time.perf_counter() - t0) / repeats, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    device = torch.device(args.device)
    rss0 = _peak_rss_mib()
    g = random_init_(PanoHeadGenerator(**RELEASE_INIT_KWARGS), torch.Generator().manual_seed(0)).to(device)
    n_values = sum(t.numel() for t in g.state_dict().values())
    print(f"PanoHead generator (random weights, release configuration): {n_values / 1e6:.1f} M values, "
          f"device {device}, torch threads {torch.get_num_threads()}; peak RSS after build "
          f"{_peak_rss_mib():.0f} MiB (before {rss0:.0f} MiB)")
    z = torch.randn(1, 512, generator=torch.Generator().manual_seed(1)).to(device)
    c = frontal_camera(1, device=device)
    rng = lambda: torch.Generator().manual_seed(2)

    with torch.no_grad():
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)
        ws = g.mapping(z, c, 0.7, 14)
        t_tri, trigrid = _timed(lambda: g.trigrid(ws, "const"), args.repeats, device)
        t_map, _ = _timed(lambda: g.mapping(z, c, 0.7, 14), args.repeats, device)
        print(f"tri-grid {tuple(trigrid.shape)}: {t_tri + t_map:.2f} s (mapping {t_map * 1e3:.1f} ms, "
              f"backbone {t_tri:.2f} s); peak RSS {_peak_rss_mib():.0f} MiB")
        t_bcg, bcg = _timed(lambda: g.background(ws, "const"), args.repeats, device)
        t_render, _ = _timed(lambda: g.synthesis(ws, c, generator=rng(), trigrid=trigrid, background=bcg),
                               args.repeats, device)
        t_full, full = _timed(lambda: g(z, c, 0.7, 14, generator=rng()), args.repeats, device)
        print(f"512² image {tuple(full['image'].shape)}: {t_full:.2f} s for the whole G(z, c); of which "
              f"background {t_bcg:.2f} s, rendering + ToRGB + SR from a cached tri-grid {t_render:.2f} s")
        print(f"peak RSS {_peak_rss_mib():.0f} MiB")
        if device.type == "cuda":
            print(f"peak CUDA memory allocated {torch.cuda.max_memory_allocated(device) / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
