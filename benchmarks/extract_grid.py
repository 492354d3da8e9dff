"""Time the sparse coarse-to-fine SDF grid against the dense reference grid, in one run.

    .venv/bin/python benchmarks/extract_grid.py [--resolution 512] [--shapes head,student]
        [--coarse 32] [--margin 1.0] [--chunk 262144] [--threads 1] [--device cpu]
        [--perturb 0.0] [--shapes trained --seed 1004 [--checkpoint C]] [--no-repair]

Shapes, over [-bound, bound]³ (default [-0.75, 0.75]³):
  head     an analytic head-like SDF: cranium, face, nose, ears and a neck leaving the grid
           through the bottom, joined by polynomial smooth-min (k = 0.04).
  trained  a trained student (``--checkpoint``, default the shipped one) over the synthetic
           teacher's tri-grid of latent ``--seed``.
  student  the student MLP (``Student(StudentConfig())``, seed 0) over a tri-grid
           (1, 3, 32, 3, 256, 256) of N(0, 0.1²) features. At geometric initialisation its SDF
           is a sphere whatever the features; ``--perturb σ`` draws the SDF head's weights from
           N(0, σ²) so that the features bend the surface (σ = 0: geometric init; 0.02 gives a
           bumpy head-sized surface, 0.1 a field full of small blobs).

Each path runs in its own (spawned) process, so the seconds and the peak memory
(resource.getrusage ru_maxrss of that process, which includes ~0.3 GiB for Python + torch) are
those of that path alone (the sparse path's grid as the pipeline keeps it, on its box:
``sparse_sdf_box``); both write their grid to a temporary .npy that the parent compares:
marching cubes on both, the larger of the two one-sided max nearest-vertex distances (voxels),
Euler characteristic V − E + F and connected components; the sparse path's crossing-edge repair
(its evaluations are part of the sparse count) is reported on its own line, and ``--no-repair``
runs the sparse path without it. Dense at 512³ with the student takes
minutes on 2 cores; ``--resolution`` lowers it (the line says what ran).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import tempfile
import time

import numpy as np
import torch

# ------------------------------------------------------------------------------------------------
# The SDFs (built inside each child process, deterministically)
# ------------------------------------------------------------------------------------------------


def _ellipsoid(p, centre, radii):
    """Approximate ellipsoid SDF (Quílez's k0·(k0 − 1)/k1 bound; close to 1-Lipschitz)."""
    q = p - torch.tensor(centre, dtype=p.dtype, device=p.device)
    r = torch.tensor(radii, dtype=p.dtype, device=p.device)
    k0 = (q / r).norm(dim=-1)
    k1 = (q / (r * r)).norm(dim=-1).clamp_min(1e-9)
    return k0 * (k0 - 1.0) / k1


def _smin(a, b, k=0.04):
    """Polynomial smooth minimum (its gradient is a convex combination: Lipschitz is kept)."""
    h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def head_sdf(p):
    """Head-like SDF at points (1, M, 3) → (1, M): PanoHead frame, y up, face toward +z."""
    d = _ellipsoid(p, (0.0, 0.08, -0.03), (0.19, 0.22, 0.23))  # cranium
    d = _smin(d, _ellipsoid(p, (0.0, -0.07, 0.06), (0.14, 0.16, 0.15)))  # face and jaw
    d = _smin(d, _ellipsoid(p, (0.0, 0.0, 0.2), (0.03, 0.05, 0.045)), 0.02)  # nose
    for sx in (-1.0, 1.0):  # ears
        d = _smin(d, _ellipsoid(p, (sx * 0.19, 0.0, -0.02), (0.03, 0.06, 0.04)), 0.02)
    radial = (p[..., [0, 2]] - torch.tensor([0.0, -0.03], dtype=p.dtype, device=p.device)).norm(dim=-1)
    neck = torch.maximum(radial - 0.1, p[..., 1] + 0.1)  # open downward: leaves the grid
    return _smin(d, neck, 0.06)


def _build(shape: str, device: torch.device, perturb: float, checkpoint: str | None = None, seed: int = 1000):
    if shape == "head":
        return head_sdf
    if shape == "trained":
        from panohair.eval.evaluate import load_student
        from panohair.teachers.synthetic.params import latent_from_seed
        from panohair.teachers.synthetic.teacher import SyntheticTeacher

        model, _ = load_student(checkpoint, device)
        model.eval()
        with torch.no_grad():
            trigrid = SyntheticTeacher(device=device).trigrid(latent_from_seed(seed).to(device))
        return lambda p: model.sdf(trigrid, p)
    if shape == "student":
        from panohair.student.model import Student, StudentConfig

        torch.manual_seed(0)
        model = Student(StudentConfig()).to(device).eval()
        if perturb > 0:
            with torch.no_grad():
                g = torch.Generator().manual_seed(1)
                model.head_sdf.weight.copy_(perturb * torch.randn(model.head_sdf.weight.shape, generator=g))
        g = torch.Generator().manual_seed(2)
        trigrid = (0.1 * torch.randn(1, 3, 32, 3, 256, 256, generator=g)).to(device)
        return lambda p: model.sdf(trigrid, p)
    raise SystemExit(f"unknown shape {shape!r} (use head, student or trained)")


def _child(path, shape, mode, resolution, bound, coarse, margin, chunk, device, threads, perturb, checkpoint,
           seed, repair, queue):
    if threads:
        torch.set_num_threads(threads)
    from panohair.extract.grid import (
        CountingSDF,
        GridSpec,
        dense_sdf_grid,
        sparse_sdf_box,
    )

    dev = torch.device(device)
    fn = CountingSDF(_build(shape, dev, perturb, checkpoint, seed))
    spec = GridSpec(resolution, bound)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    if mode == "dense":
        grid = dense_sdf_grid(fn, spec, device=dev, chunk=chunk)
        stats = {"levels": [], "repair": None}
    else:
        grid, stats = sparse_sdf_box(fn, spec, coarse=coarse, margin=margin, device=dev, chunk=chunk,
                                      repair=repair)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # the box, as the pipeline holds it
    np.save(path, grid if mode == "dense" else grid.full())
    queue.put({"evaluations": fn.evaluations, "seconds": seconds, "peak_kib": peak, "base_kib": base,
                   "levels": stats["levels"], "repair": stats["repair"], "max_batch": fn.max_batch,
               "box": stats.get("box")})


def _run(ctx, tmp, mode, shape, args):
    path = os.path.join(tmp, f"{shape}_{mode}.npy")
    queue = ctx.Queue()
    proc = ctx.Process(target=_child, args=(path, shape, mode, args.resolution, args.bound, args.coarse,
                                            args.margin, args.chunk, args.device, args.threads,
                                            args.perturb, args.checkpoint, args.seed, not args.no_repair,
                                            queue))
    proc.start()
    result = queue.get()
    proc.join()
    if proc.exitcode != 0:
        raise SystemExit(f"{mode} {shape} failed (exit {proc.exitcode})")
    result["path"] = path
    return result


def _fmt_s(s: float) -> str:
    return f"{s:.2f} s" if s < 10 else f"{s:.0f} s" if s < 600 else f"{s / 60:.1f} min"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--bound", type=float, default=0.75)
    ap.add_argument("--shapes", default="head,student")
    ap.add_argument("--coarse", type=int, default=32)
    ap.add_argument("--margin", type=float, default=1.0)
    ap.add_argument("--chunk", type=int, default=2**18)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads in each child (0: torch's default)")
    ap.add_argument("--perturb", type=float, default=0.0)
    ap.add_argument("--checkpoint", default=None, help="student checkpoint for the 'trained' shape (default: shipped)")
    ap.add_argument("--seed", type=int, default=1000, help="latent seed for the 'trained' shape")
    ap.add_argument("--no-repair", action="store_true", help="sparse grid without its crossing-edge repair")
    args = ap.parse_args()

    from panohair.extract.grid import GridSpec, surface_agreement

    spec = GridSpec(args.resolution, args.bound)  # validates
    r = spec.resolution
    ctx = mp.get_context("spawn")
    print(f"torch {torch.__version__}, device {args.device}, threads per child "
          f"{args.threads or 'default'} (OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}); "
          f"grid {r}³ over [-{spec.bound:g}, {spec.bound:g}]³, voxel {spec.spacing:.5f}; "
          f"sparse: coarse {args.coarse}, margin {args.margin:g}; chunk {args.chunk}")
    with tempfile.TemporaryDirectory(prefix="extract_grid_") as tmp:
        for shape in [s.strip() for s in args.shapes.split(",") if s.strip()]:
            label = "analytic head" if shape == "head" else (
                f"trained student, seed {args.seed}" if shape == "trained" else
                "student MLP, geometric init" if args.perturb == 0 else f"student MLP, perturb {args.perturb:g}")
            sp = _run(ctx, tmp, "sparse", shape, args)
            de = _run(ctx, tmp, "dense", shape, args)
            sparse_grid, dense_grid = np.load(sp["path"]), np.load(de["path"])
            t0 = time.perf_counter()
            agree = surface_agreement(dense_grid, sparse_grid, spec.bound)
            t_mc = time.perf_counter() - t0
            signs = float((np.sign(sparse_grid) != np.sign(dense_grid)).mean())
            del sparse_grid, dense_grid
            for lv in sp["levels"]:
                print(f"  {shape} sparse level stride {lv['stride']:>2} (lattice {lv['lattice']}³): "
                      f"{lv['evaluations']:>9,} evaluations, {lv['cells_refined']:>8,} cells refined, "
                      f"{lv['seconds']:.2f} s")
            rep = sp["repair"]
            print(f"  {shape} sparse crossing-edge repair: {rep['evaluations']:,} evaluations in "
                  f"{rep['rounds']} rounds, {rep['seconds']:.2f} s")
            mib = lambda kib: kib / 1024
            print(f"  {shape} peak RSS: sparse {mib(sp['peak_kib']):.0f} MiB, dense {mib(de['peak_kib']):.0f} MiB "
                  f"(process before the grid: {mib(sp['base_kib']):.0f} / {mib(de['base_kib']):.0f} MiB; "
                  f"largest sdf_fn batch {sp['max_batch']:,} / {de['max_batch']:,} points; the sparse grid's "
                  f"box {' x '.join(map(str, sp['box']))}, {np.prod(sp['box']) / r**3:.0%} of the cube)")
            print(f"  {shape} surfaces: {agree['vertices_a']:,} dense vs {agree['vertices_b']:,} sparse vertices, "
                  f"Euler {agree['euler_a']} vs {agree['euler_b']}, components {agree['components_a']} vs "
                  f"{agree['components_b']}, voxels with a different sign {signs:.2e} "
                  f"(marching cubes + comparison {t_mc:.1f} s)")
            topo = "same topology" if agree["same_topology"] else "DIFFERENT TOPOLOGY"
            print(f"sparse vs dense at {r}³ ({label}): {sp['evaluations']:.2e} vs {de['evaluations']:.2e} "
                  f"evaluations ({de['evaluations'] / sp['evaluations']:.0f}x fewer), "
                  f"{_fmt_s(sp['seconds'])} vs {_fmt_s(de['seconds'])} ({de['seconds'] / sp['seconds']:.1f}x), "
                  f"max vertex distance {agree['max_vertex_distance']:.2f} voxel, {topo}", flush=True)


if __name__ == "__main__":
    main()
