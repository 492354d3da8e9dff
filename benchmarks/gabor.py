"""Time the batched torch Gabor orientation map against an OpenCV filter2D loop, in one run.

    .venv/bin/python benchmarks/gabor.py [--size 512] [--repeats 5] [--device cpu]

Both sides compute the whole map (grey, DoG, 180 responses, argmax, V, confidence) in float32
on the same image; the baseline is ``orientation_map_reference(..., dtype=np.float32)``:
one ``cv2.filter2D(BORDER_WRAP)`` call per kernel plus NumPy reductions. Medians of
``--repeats`` runs after one warm-up run. Ratios > 1 mean torch is faster.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np
import scipy.ndimage as ndi
import torch

from panohair.supervision.gabor import orientation_map, orientation_map_reference


def test_image(size: int, seed: int) -> np.ndarray:
    """(size, size, 3) float32 RGB in [0, 1]: smoothed noise, wavy stripes, a little grain."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:size, :size].astype(np.float64)
    wave = np.cos(2 * np.pi * 0.22 * (x * np.cos(0.6) - y * np.sin(0.6) + 6 * np.sin(y / 40)))
    base = 0.5 + 0.2 * wave + ndi.gaussian_filter(rng.normal(size=(size, size)), 3)
    rgb = base[..., None] * np.array([1.0, 0.8, 0.6]) + 0.03 * rng.normal(size=(size, size, 3))
    return np.clip(rgb, 0, 1).astype(np.float32)


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    s, dev = args.size, torch.device(args.device)

    def sync():
        if dev.type == "cuda":
            torch.cuda.synchronize()

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {dev}; "
          f"opencv {cv2.__version__}, threads {cv2.getNumThreads()}")
    imgs = [test_image(s, seed) for seed in range(args.batch)]
    one = torch.from_numpy(imgs[0]).permute(2, 0, 1)[None].to(dev)
    batch = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).contiguous().to(dev)

    t_cv = median_time(lambda: orientation_map_reference(imgs[0], dtype=np.float32), args.repeats)
    for method in ("direct", "fft"):
        def run_one(m=method):
            orientation_map(one, method=m)
            sync()
        t = median_time(run_one, args.repeats)
        print(f"gabor {s}x{s}: torch {method} {t:.3f} s, opencv filter2D loop {t_cv:.3f} s, "
              f"ratio {t_cv / t:.1f}x")

    def run_batch():
        orientation_map(batch)
        sync()
    t_b = median_time(run_batch, max(1, args.repeats // 2))
    per = t_b / args.batch
    print(f"gabor {args.batch}x{s}x{s} batch: torch direct {per:.3f} s per image "
          f"({t_b:.3f} s total), opencv filter2D loop {t_cv:.3f} s per image, "
          f"ratio {t_cv / per:.1f}x")

    # agreement on the timed image (same argmax bin), as a sanity check of the comparison
    a = orientation_map(one).index[0].cpu().numpy()
    b = orientation_map_reference(imgs[0], dtype=np.float32).index
    print(f"same bin as the opencv loop on {100 * (a == b).mean():.2f} % of pixels")


if __name__ == "__main__":
    main()
