"""Latent → closed hair volume: seconds, peak memory, agreement with the teacher's true hair volume.

    .venv/bin/python benchmarks/hair_volume.py [--seeds 1000-1099] [--resolution 512]
        [--checkpoint C] [--truth-fields] [--threads 0]

For each seed: the synthetic teacher's tri-grid, the student's SDF on the sparse grid, marching
cubes, labels and orientations at the vertices, the hair surface and the hair volume (the same
stages as ``panohair extract``, timed per stage, the head model's fit to the hair's shell and its
shrink under the hair included; ``--head-fit`` as in ``panohair extract`` (teacher, the default:
the fit on the teacher's surface; shell: on the student's; universal: the universal fit unfitted),
``--min-thickness`` and ``--shallow-share`` set the shrink). The volume's voxels are
compared with the true hair volume {hair_sdf < 0} ∖ head on the same voxels (volumetric IoU), and
the mesh is checked watertight and manifold. ``--truth-fields`` replaces the student by the
teacher's exact SDF and labels (the pipeline's ceiling: what the scalp model's universal fit and the voxel boolean cost
on their own); ``--surface truth`` or ``--labels truth`` replaces only one of the two (which of the
student's errors costs the IoU); ``--scalp truth`` replaces the pipeline's head model by the
seed's true head and ``--scalp skin-fit`` fits the template to the student's skin vertices per
head (scale and translation: a per-head fit to the skin alone; their timings include the
pipeline's volume computed first). Peak memory: the pipeline's, the largest resident set
between a seed's start and its volume (Linux VmHWM, reset per seed through /proc/self/clear_refs;
includes Python + torch, ~0.3 GiB, and not the benchmark's own checks after it), and the
process's ru_maxrss over the whole run (those checks included).
With the student, the last line also gives |∇s| at its surface vertices (untimed).

Baseline measured in the same run: the first seed is also extracted with the dense SDF grid (the
reference path), and the line reports the sparse/dense ratio of seconds and evaluations
(``--no-dense-baseline`` skips it: at 512³ it takes minutes).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
import resource
import time

import numpy as np
import torch


def _truth_occupancy(heads, vol) -> np.ndarray:
    occ = vol.occupancy()
    axes = [vol.origin[i] + vol.spacing * np.arange(n) for i, n in enumerate(occ.shape)]
    out = np.zeros(occ.shape, bool)
    xs = torch.from_numpy(axes[0].astype(np.float32))
    yy, zz = np.meshgrid(axes[1], axes[2], indexing="ij")
    yz = torch.from_numpy(np.stack([yy, zz], -1).reshape(-1, 2).astype(np.float32))
    with torch.no_grad():
        for i, x in enumerate(xs):  # one x-slab at a time: bounded memory
            p = torch.cat([x.expand(len(yz), 1), yz], 1)[None]
            head, hair = heads.sdf_parts(p)
            out[i] = (torch.maximum(hair, -head)[0] < 0).reshape(occ.shape[1:]).numpy()
    return out


def _reset_peak() -> bool:
    """Reset the process's resident-set high-water mark (Linux ≥ 4.0; ru_maxrss with it); False
    where it cannot."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _peak_gib() -> float:
    """The resident-set high-water mark since the last reset (GiB; ru_maxrss where no VmHWM)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024 ** 2
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2


def _gradient_norms(model, trigrid, vertices: np.ndarray, chunk: int = 1 << 16) -> np.ndarray:
    """|∇s| of the student's SDF at the head mesh's vertices (V,): how far it is from a distance."""
    out = []
    for part in torch.from_numpy(vertices).split(chunk):
        x = part[None].clone().requires_grad_(True)
        (g,) = torch.autograd.grad(model.sdf(trigrid, x).sum(), x)
        out.append(g[0].norm(dim=-1))
    return torch.cat(out).numpy() if out else np.zeros(0, np.float32)


def _diagnostic_scalp(kind: str, heads, head):
    """The procedural scalp model with its head SDF replaced by the true head's ("truth"), or
    placed by a scale and translation fitted to the student's skin vertices above the neck
    ("skin-fit", 4000 of them)."""
    from panohair.volume import scalp as sc

    if kind == "truth":
        return replace(sc.procedural_scalp(), head_sdf=sc._numpy_sdf(lambda x: heads.head_sdf(x[None])[0]))
    skin = head.vertices[(head.hair < 0.5) & (head.vertices[:, 1] > -0.2)]
    pick = np.random.default_rng(0).choice(len(skin), min(4000, len(skin)), replace=False)
    s, t, _ = sc.fit_similarity(torch.from_numpy(skin[pick]), sc.template_sdf, *sc.UNIVERSAL_FIT)
    return sc.procedural_scalp((s, t))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1099")
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--truth-fields", action="store_true", help="--surface truth --labels truth")
    ap.add_argument("--surface", choices=("student", "truth"), default="student",
                    help="whose SDF gives the head-and-hair surface")
    ap.add_argument("--labels", choices=("student", "truth"), default="student",
                    help="whose hair labels its vertices get")
    ap.add_argument("--scalp", choices=("pipeline", "truth", "skin-fit"), default="pipeline",
                    help="the head model the volume is cut with (truth, skin-fit: diagnostics)")
    ap.add_argument("--head-fit", choices=("shell", "teacher", "universal"), default="teacher",
                    help="how the head model is placed per head (HeadOptions.head_fit)")
    ap.add_argument("--min-thickness", type=float, default=None,
                    help="volume.under_hair's min_thickness (world units; default its MIN_HAIR_THICKNESS)")
    ap.add_argument("--shallow-share", type=float, default=None,
                    help="volume.under_hair's share (default its SHALLOW_SHARE; 1: the universal fit unshrunk)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the per-seed rows here")
    ap.add_argument("--no-dense-baseline", action="store_true")
    args = ap.parse_args()
    if args.truth_fields:
        args.surface = args.labels = "truth"
    args.truth_fields = args.surface == args.labels == "truth"
    mixed = args.surface != args.labels
    if args.scalp != "pipeline" and (args.truth_fields or mixed):
        ap.error("--scalp truth/skin-fit applies to the student's surface and labels only")
    if args.threads:
        torch.set_num_threads(args.threads)

    from panohair.config import HeadOptions
    from panohair.eval.evaluate import parse_seeds
    from panohair.extract.grid import GridSpec, sparse_sdf_box
    from panohair.extract.head import HeadMesh, extract_head, vertex_attributes
    from panohair.extract.mesh import is_manifold, is_watertight, marching_cubes
    from panohair.extract.pipeline import extract_seed, sdf_surface, setup_extraction
    from panohair.teachers.synthetic.fields import SyntheticHeads
    from panohair.volume.hair_volume import hair_volume
    from panohair.volume.head_fit import place_head_model

    fit_args = {k: v for k, v in (("min_thickness", args.min_thickness), ("share", args.shallow_share)) if v is not None}
    seeds = parse_seeds(args.seeds)
    setup = None if args.truth_fields else setup_extraction(HeadOptions(resolution=args.resolution, checkpoint=args.checkpoint))
    if setup is not None:
        setup = replace(setup, head_fit=args.head_fit, under_hair=fit_args)
    spec = GridSpec(args.resolution, 0.75)
    rows, grads = [], []
    windowed, process_peak = True, 0.0
    for seed in seeds:
        heads = SyntheticHeads.from_seed(seed)
        process_peak = max(process_peak, _peak_gib())  # the reset clears ru_maxrss too
        windowed &= _reset_peak()
        t0 = time.perf_counter()
        if args.truth_fields or mixed:
            from panohair.teachers.registry import seed_latent
            from panohair.volume.scalp import procedural_scalp

            trigrid = None
            if mixed:
                with torch.no_grad():
                    trigrid = setup.teacher.trigrid(seed_latent(setup.teacher, seed).to(setup.device))
            if args.surface == "truth":
                grid, gstats = sparse_sdf_box(lambda p: heads.sdf(p), spec)
                v, f = marching_cubes(grid.full(), spec.bound)
                # the keys extract_head's stats use, so that every branch is read alike below
                grid_stats = {"grid_evaluations": gstats["evaluations"],
                              "grid_repair_evaluations": gstats["repair"]["evaluations"],
                              "grid_repair_seconds": gstats["repair"]["seconds"]}
            else:
                student_head = extract_head(setup.model, trigrid, spec)
                grid, v, f = student_head.sdf, student_head.vertices, student_head.faces
                grid_stats = student_head.stats
            if args.labels == "truth":
                with torch.no_grad():
                    lab = heads.hair_label(torch.from_numpy(v)[None])[0].numpy()
            else:
                lab = vertex_attributes(setup.model, trigrid, v)[0]
            head = HeadMesh(v, f, lab, np.zeros_like(v), grid, grid_stats)
            scalp = place_head_model(procedural_scalp() if setup is None else setup.scalp, head, args.head_fit, fit_args,
                                     surface=sdf_surface(heads.sdf))
            vol = hair_volume(head, scalp)
            timings = {"total": time.perf_counter() - t0}
            pipeline_peak = _peak_gib()
        else:
            ex, timings = extract_seed(setup, seed)
            pipeline_peak = _peak_gib()
            vol, scalp = ex.volume, ex.scalp
            grid_stats = ex.head.stats
            timings = {**timings, "total": sum(timings.values())}
            grads.append(_gradient_norms(setup.model, ex.trigrid, ex.head.vertices))
            if args.scalp != "pipeline":
                scalp = _diagnostic_scalp(args.scalp, heads, ex.head)
                vol = hair_volume(ex.head, scalp)
        occ = vol.occupancy()
        truth = _truth_occupancy(heads, vol) if occ.size else np.zeros(0, bool)
        union = (occ | truth).sum()
        iou = float((occ & truth).sum() / union) if union else 0.0
        closed = bool(len(vol.faces)) and is_watertight(vol.faces) and is_manifold(vol.faces, len(vol.vertices))
        row = {"seed": seed, "iou": round(iou, 4), "closed": closed, "faces": len(vol.faces),
               "stretch": [round(a, 4) for a in scalp.stretch], "shrink": round(scalp.shrink, 4), "seconds": round(timings["total"], 3), "peak_gib": round(pipeline_peak, 3), "evaluations": int(grid_stats["grid_evaluations"]),
               "repair_evaluations": int(grid_stats["grid_repair_evaluations"]),
               "repair_seconds": round(float(grid_stats["grid_repair_seconds"]), 3),
               "timings": {k: round(v, 3) for k, v in timings.items()}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    peak = max(process_peak, _peak_gib())
    baseline = ""
    if not args.no_dense_baseline and not mixed:
        if args.truth_fields:
            from panohair.extract.grid import dense_sdf_grid

            t0 = time.perf_counter()
            dense_sdf_grid(lambda p: SyntheticHeads.from_seed(seeds[0]).sdf(p), spec)
            dense_s, dense_evals = time.perf_counter() - t0, args.resolution ** 3
            sparse_s = rows[0]["seconds"]
        else:
            dense_setup = replace(setup_extraction(HeadOptions(resolution=args.resolution, checkpoint=args.checkpoint),
                                                   sparse=False), head_fit=args.head_fit, under_hair=fit_args)
            _, dt = extract_seed(dense_setup, seeds[0])
            dense_s, dense_evals = sum(dt.values()), args.resolution ** 3
            sparse_s = rows[0]["seconds"]
        what_dense = "the dense grid alone" if args.truth_fields else "the dense grid"
        baseline = (f"; seed {seeds[0]} with {what_dense}: {dense_s:.1f} s vs {sparse_s:.1f} s sparse "
                    f"({dense_s / sparse_s:.1f}x), {dense_evals:.2e} vs {rows[0]['evaluations']:.2e} evaluations "
                    f"({dense_evals / rows[0]['evaluations']:.0f}x fewer)")
    pipeline = max(r["peak_gib"] for r in rows)
    ious = np.array([r["iou"] for r in rows])
    secs = np.array([r["seconds"] for r in rows])
    what = ("exact teacher fields" if args.truth_fields else "student" if not mixed
            else f"{args.surface} surface, {args.labels} labels")
    if args.scalp != "pipeline":
        what += f", head model: {args.scalp}"
    elif args.head_fit != "teacher":
        what += f", head model: the {args.head_fit} fit"
    print(f"hair volume at {args.resolution}³ ({what}), {len(rows)} seeds: IoU vs true volume mean {ious.mean():.3f} "
          f"(min {ious.min():.3f}, {int((ious >= 0.8).sum())} of {len(rows)} ≥ 0.8); closed (watertight and "
          f"manifold) {sum(r['closed'] for r in rows)} of {len(rows)}; latent → volume median {np.median(secs):.1f} s "
          f"(max {secs.max():.1f} s); peak RSS {pipeline:.2f} GiB in the pipeline{'' if windowed else ' (not windowed here)'}, "
          f"{peak:.2f} GiB in the process{baseline}")
    rep = np.array([r["repair_evaluations"] for r in rows])
    rep_s = np.array([r["repair_seconds"] for r in rows])
    shrunk = np.array([r["shrink"] for r in rows])
    if args.scalp == "pipeline" and (shrunk < 1).any():
        print(f"the head model shrunk under the hair (volume.under_hair) on {int((shrunk < 1).sum())} of {len(rows)} "
              f"seeds, by {shrunk.min():.4f}-{shrunk[shrunk < 1].max():.4f}")
    print(f"sparse grid's crossing-edge repair: {int((rep > 0).sum())} of {len(rows)} seeds needed it, "
          f"{int(rep.sum())} evaluations in all (max {int(rep.max())} on one seed); its time median "
          f"{np.median(rep_s):.2f} s, max {rep_s.max():.2f} s (part of the SDF grid's)")
    if grads:
        g = np.concatenate(grads)
        q = np.percentile(g, [5, 50, 95])
        print(f"the student's |∇s| at its surface vertices (a distance would give 1): median {q[1]:.2f}, "
              f"5-95 % {q[0]:.2f}-{q[2]:.2f}, max {g.max():.1f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
