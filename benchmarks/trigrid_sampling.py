"""Tri-grid sampling: PanoHead's (C, D, H, W) layout against the channels-innermost one, in one run.

    .venv/bin/python benchmarks/trigrid_sampling.py [--points 262144] [--seed 1000] [--repeats 5]

The synthetic teacher's tri-grid of latent ``--seed`` (1, 3, 32, 3, 256, 256), sampled by
:func:`panohair.student.trigrid.sample_trigrid` at ``--points`` points in two orders: extraction
order (consecutive nodes of a 512³ lattice around the head, as the SDF grid asks for them) and
random points in the head's box (as training asks). For each: the forward pass, and forward +
backward to the points and the tri-grid (what inversion needs). The baseline is the same call on
the same values stored in PanoHead's layout (``.contiguous()``); the line prints both and the ratio.
"""

from __future__ import annotations

import argparse
import time

import torch


def _seconds(fn, repeats: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1 << 18)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from panohair.extract.grid import GridSpec
    from panohair.student.trigrid import sample_trigrid, sampling_layout
    from panohair.teachers.registry import make_teacher, seed_latent

    teacher = make_teacher("synthetic", None, device=torch.device("cpu"))
    with torch.no_grad():
        fast = sampling_layout(teacher.trigrid(seed_latent(teacher, args.seed)))
    plain = fast.contiguous()
    assert torch.equal(fast, plain)

    spec = GridSpec(512)
    ax = torch.from_numpy(spec.axis().astype("float32"))
    i = torch.arange(args.points) + 200 * 512 * 512  # x index 200 onward: through the head
    lattice = torch.stack([ax[i // (512 * 512)], ax[(i // 512) % 512], ax[i % 512]], -1)[None]
    g = torch.Generator().manual_seed(0)
    box = ((torch.rand(1, args.points, 3, generator=g) - 0.5) * torch.tensor([0.5, 0.6, 0.55]))
    torch.set_grad_enabled(False)
    print(f"tri-grid {tuple(fast.shape)}, {args.points} points, {torch.get_num_threads()} threads")
    for name, pts in (("extraction order", lattice), ("random in the box", box)):
        rows = {}
        for layout, tg in (("PanoHead layout", plain), ("channels innermost", fast)):
            fwd = _seconds(lambda: sample_trigrid(tg, pts), args.repeats)
            with torch.enable_grad():
                t = tg.clone().requires_grad_(True)
                p = pts.clone().requires_grad_(True)
                bwd = _seconds(lambda: sample_trigrid(t, p).square().sum().backward(), max(1, args.repeats // 2))
            rows[layout] = (fwd, bwd)
        (f0, b0), (f1, b1) = rows["PanoHead layout"], rows["channels innermost"]
        print(f"{name}: forward {f1:.3f} s vs {f0:.3f} s in PanoHead's layout ({f0 / f1:.2f}x); "
              f"forward + backward {b1:.3f} s vs {b0:.3f} s ({b0 / b1:.2f}x)")


if __name__ == "__main__":
    main()
