"""Strand growth: seconds for 10,000 × 100 strands, and agreement with the synthetic teacher's truth.

    .venv/bin/python benchmarks/strands.py [--seeds 1000-1004] [--strands 10000] [--resolution 512]
        [--checkpoint C | --truth-fields] [--rise-range LO HI] [--max-length L]
        [--head-fit teacher|shell|universal] [--lift-views N | --true-surface-orientation]
        [--true-hair-labels] [--max-divert DEG [--divert-turn-limit DEG_PER_CM]]
    .venv/bin/python benchmarks/strands.py --carry-ceiling [--seeds 1000-1099]
    .venv/bin/python benchmarks/strands.py --merge docs/strands/ear/seeds_*.jsonl [--by-curl]

``--save FILE`` appends each seed's row to FILE as it is done; ``--merge FILE…`` pools the rows of
such files (or of a run's printed lines) into one summary, as one run over all those seeds would
print it (the means of the seeds' means), so the standard set can be run in shards. ``--by-curl``
(with a run or ``--merge``) adds the same summary for the seeds in each band of the synthetic
teacher's ``curl`` (split at :data:`CURL_EDGES`): where the angle and the lengths figures are lost.

Per seed, after the extraction (student, or with ``--truth-fields`` the teacher's exact SDF,
labels and orientations — the strand stage's own ceiling): roots, growth and optimisation timed;
then, against the truth, the mean angle between strand segments (past each strand's rise from the
scalp) and the true orientation field at their midpoints, the share of strand points inside the
extracted hair volume (within one voxel) and inside the true one (within 3 mm; the others split
into those inside the true head and those past the true hair), the share of strands entering
the true head by more than 3 mm (and the head model's SDF at those points, 10/50/90 % quantiles in
mm: about 0 where the model itself lies that deep inside the true head), and the ratio of each
strand's length (past the rise) to the true strand traced from the same root (projected onto the
true scalp) and the same relative height in the hair (our rise over our volume's thickness there;
the true strand keeps the level it starts on, so its length depends on that height) — the share
within 20 %; and the same against a true strand started at the teacher's own random height
(15–85 %), as first measured.
(The true strands are traced at 1 mm steps since stop 46; at the earlier 3 mm, tight curls ended
at their first sharp turn, and the lengths figure compared against strands a sixth as long on
seed 1008.)
At the same midpoints, the angle between the true orientation there and at the outer-surface
point above (:func:`panohair.teachers.synthetic.truth.carried_truth_angle`): what a field carried
from the surface, even one with the exact surface orientations, gives at those points — the
bound on the first figure that the strands' depths leave. ``--carry-ceiling`` measures only that
bound, at uniform points inside the true hair volume, with no student and no strands (seconds
per seed).
And the orientation field the strands follow (carried from the hair surface into the volume),
against the truth at 30,000 random points inside both volumes; with a student,
also its orientation head read at those points directly (the alternative the carrying replaces);
and the strands' segments against that field at their midpoints (how closely growth follows it).

The hair surface's own orientations against the truth at its vertices
(``surface_orientation_angle_deg``): what the strands' field is carried from. ``--lift-views N``
lifts the teacher's Gabor orientations onto it (:mod:`panohair.extract.orientation_lift`);
``--true-surface-orientation`` puts the exact ones there instead, on the student's geometry: the
most any better surface orientation can give the strands. ``--true-hair-labels`` gives the
student's head mesh the teacher's exact hair labels at its vertices, then places the head model
and closes the hair volume again from them: what any better hair label can give (the strands
crossing the head pass through the teacher's ears, which the student labels hair).

Where the lengths differ (per row): what ended the true strands (``true_stop_share``, over
:data:`panohair.teachers.synthetic.strands.STOP_REASONS`) and our length ratio for each such end
(``length_ratio_median_by_true_stop``), and the median path length over the distance from end to
end of ours (past the rise) and of the true strands (``tortuosity_ours_true``): a surplus of
length with the same ends is a longer path, not a later stop. ``--max-divert DEG`` stops a strand
where keeping its depth would turn a step further than DEG from the field (the teacher's tracer
stops at 25°; :func:`panohair.strands.grow.grow_strands`); ``--divert-turn-limit`` (degrees per cm)
applies that stop only to strands whose mean turning so far is below it (straight hair, not curls).

``--rise-range`` grows the strands to other heights in the hair than the default
(:data:`panohair.strands.grow.RISE_RANGE`; ``0.3 0.9`` was the default until stop 46, ``0.15 0.85``
before it), ``--max-length``
caps them at another length than :data:`panohair.strands.grow.MAX_LENGTH`; ``--head-fit``
as in ``panohair extract``: teacher (the default) roots them on the head model fitted per head to
the teacher's surface, shell on the one fitted to the student's, universal on the universal fit's.

Baseline in the same run: the optimisation stage's time against growth's (how much the
NeuralHaircut-style refinement costs), and the angles (to the true field and to the field they
follow) of the same strands before it, grown again from the same roots.
"""

from __future__ import annotations

import argparse
import bisect
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from panohair.teachers.synthetic.params import CURLY_Q_MIN


def _segments(points: torch.Tensor, rise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The strand segments past the rise (K, 3) and their midpoints (K, 3)."""
    seg = points[:, 1:] - points[:, :-1]
    mid = 0.5 * (points[:, 1:] + points[:, :-1])
    arclength = torch.cumsum(seg.norm(dim=-1), 1)
    ok = (seg.norm(dim=-1) > 1e-7) & (arclength > rise[:, None] + 1e-4)
    return seg[ok], mid[ok]


def _angles(points: torch.Tensor, rise: torch.Tensor, heads, field=None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Angles (degrees) of the strand segments past the rise to the true orientation at their
    midpoints, and (with ``field``) to the orientation field the strands were grown along."""
    seg, mid = _segments(points, rise)
    with torch.no_grad():
        targets = [heads.orientation(mid[None])[0]] + ([] if field is None else [field(mid, seg)])
    out = [torch.rad2deg(torch.acos(F.cosine_similarity(seg, o, dim=-1).abs().clamp(max=1))) for o in targets]
    return out[0], (out[1] if field is not None else None)


DEPTH_BINS = {"0-5mm": (0, 0.005), "5-15mm": (0.005, 0.015), "15-30mm": (0.015, 0.03), ">30mm": (0.03, 9.0)}
"""Depth under the outer surface (world units) of the by-depth figures."""


def _by_depth(values: torch.Tensor, depth: torch.Tensor) -> dict:
    return {name: round(float(values[(depth >= a) & (depth < b)].mean()), 2)
            for name, (a, b) in DEPTH_BINS.items() if ((depth >= a) & (depth < b)).any()}


def _carry_ceiling(seeds, count: int = 6000) -> None:
    """``--carry-ceiling``: per seed, at ``count`` uniform points inside the true hair volume, the
    angle between the true orientation there and at the outer-surface point above
    (:func:`panohair.teachers.synthetic.truth.carried_truth_angle`), by depth; no student, no
    strands."""
    from panohair.teachers.synthetic.fields import SyntheticHeads
    from panohair.teachers.synthetic.truth import carried_truth_angle

    rows = []
    for seed in seeds:
        heads = SyntheticHeads.from_seed(seed)
        g = torch.Generator().manual_seed(seed)
        p = torch.rand(150 * count, 3, generator=g) - 0.5
        with torch.no_grad():
            head, hair = (a[0] for a in heads.sdf_parts(p[None]))
            p = p[(hair < 0) & (head > 0)][:count]
            depth = -heads.hair_sdf(p[None])[0]
        a = carried_truth_angle(heads, p)
        rows.append({"seed": seed, "points": len(p), "carried_truth_angle_deg": round(float(a.mean()), 2),
                     "by_depth_deg": _by_depth(a, depth)})
        print(json.dumps(rows[-1]), flush=True)
    per_seed = np.array([r["carried_truth_angle_deg"] for r in rows])
    print(f"the true orientation against the true one at the surface point above ({len(rows)} seeds, "
          f"{count} points each inside the true hair volume): {per_seed.mean():.1f}° mean of the seeds' means "
          f"(median {np.median(per_seed):.1f}°, {per_seed.min():.1f}-{per_seed.max():.1f}°; "
          f"{(per_seed <= 15).sum()} of {len(rows)} seeds at most 15°)")


def _field_angles(ex, volume, surface, heads, model, seed: int, count: int = 30000) -> tuple[dict, object]:
    """Mean angle (degrees) to the true orientation at random points inside both the extracted
    and the true hair volume: of the orientation field the strands follow (carried from the hair
    surface), also by depth under the outer surface (``surface``: the distance field), and — with
    a student — of the student's orientation head read there directly. Returns (those angles, the
    field)."""
    from panohair.strands.fields import orientation_field

    field = orientation_field(ex.hair.vertices, ex.hair.orientation, volume)
    g = torch.Generator().manual_seed(seed)
    lo, hi = (torch.from_numpy(f(ex.volume.vertices, 0)) for f in (np.min, np.max))
    p = lo + (hi - lo) * torch.rand(20 * count, 3, generator=g)
    with torch.no_grad():
        head, hair = (a[0] for a in heads.sdf_parts(p[None]))
        p = p[(volume(p) < 0) & (torch.maximum(hair, -head) < 0)][:count]
        true = heads.orientation(p[None])[0]
        out = {"field_angle_deg": field(p, true)}
        if model is not None:
            out["student_head_angle_deg"] = model.hair_and_orientation(ex.trigrid, p[None])[1][0]
        depth = surface(p)
    deg = {k: torch.rad2deg(torch.acos(F.cosine_similarity(v, true, dim=-1).abs().clamp(max=1))) for k, v in out.items()}
    row = {k: round(float(v.mean()), 2) for k, v in deg.items()}
    row["field_angle_by_depth_deg"] = _by_depth(deg["field_angle_deg"], depth)
    return row, field


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1004")
    ap.add_argument("--strands", type=int, default=10000)
    ap.add_argument("--resolution", type=int, default=512)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--truth-fields", action="store_true")
    ap.add_argument("--rise-range", type=float, nargs=2, metavar=("LO", "HI"), default=None,
                    help="shares of the hair's thickness between which strands rise (default: RISE_RANGE)")
    ap.add_argument("--max-length", type=float, default=None,
                    help="the longest strand, world units (default: MAX_LENGTH; 0.7 until stop 46)")
    ap.add_argument("--head-fit", choices=("shell", "teacher", "universal"), default="teacher",
                    help="how the head model is placed per head (HeadOptions.head_fit)")
    ap.add_argument("--lift-views", type=int, default=0,
                    help="lift the teacher's Gabor orientations from this many views onto the hair surface")
    ap.add_argument("--true-surface-orientation", action="store_true",
                    help="the student's geometry with the teacher's exact orientations on the hair surface "
                         "(what any better surface orientation, the lift's included, can give)")
    ap.add_argument("--true-hair-labels", action="store_true",
                    help="the student's geometry with the teacher's exact hair labels at its vertices, "
                         "the head model and the hair volume placed again from them")
    ap.add_argument("--max-divert", type=float, default=None, metavar="DEG",
                    help="stop a strand where keeping its depth turns a step more than DEG from the field")
    ap.add_argument("--divert-turn-limit", type=float, default=None, metavar="DEG_PER_CM",
                    help="with --max-divert: stop only strands whose mean turning so far is below this")
    ap.add_argument("--save", default=None, metavar="FILE",
                    help="also append each seed's row to FILE (JSON lines), for --merge")
    ap.add_argument("--merge", nargs="+", default=None, metavar="FILE",
                    help="only pool the rows in these files (--save, or a run's printed lines) into the summary")
    ap.add_argument("--by-curl", action="store_true",
                    help="also summarise the seeds in each band of the teacher's curl parameter")
    ap.add_argument("--carry-ceiling", action="store_true",
                    help="only the teacher's bound on any field carried from the surface (no student, no strands)")
    args = ap.parse_args()

    from panohair.config import HeadOptions
    from panohair.eval.evaluate import parse_seeds
    from panohair.eval.metrics import angle3d_per_point_deg
    from panohair.extract.grid import GridSpec, sparse_sdf_box
    from panohair.extract.hair_surface import hair_surface
    from panohair.extract.head import HeadMesh
    from panohair.extract.mesh import marching_cubes
    from panohair.extract.pipeline import (Extraction, extract_seed, extraction_from_head, head_model_options,
                                           sdf_surface, setup_extraction)
    from panohair.errors import InputError
    from panohair.strands.grow import MAX_LENGTH, RISE_RANGE, check_divert_options, hair_thickness
    from panohair.strands.pipeline import grow_from_extraction, strand_fields
    from panohair.teachers.synthetic.fields import SyntheticHeads
    from panohair.teachers.synthetic.strands import STOP_REASONS, trace_strands
    from panohair.teachers.synthetic.truth import carried_truth_angle
    from panohair.volume.hair_volume import hair_volume
    from panohair.volume.scalp import procedural_scalp
    from panohair.volume.head_fit import place_head_model

    if args.merge:
        _merge(args.merge, by_curl=args.by_curl)
        return
    if args.carry_ceiling and args.by_curl:
        ap.error("--by-curl splits strand rows: not with --carry-ceiling")
    if args.carry_ceiling:
        _carry_ceiling(parse_seeds(args.seeds))
        return
    try:  # before any extraction: a bad stop option fails at once
        check_divert_options(args.max_divert, args.divert_turn_limit)
    except InputError as e:
        ap.error(str(e))
    if args.true_hair_labels and (args.truth_fields or args.lift_views):
        ap.error("--true-hair-labels replaces the student's hair labels and builds its hair surface again: "
                 "not with --truth-fields or --lift-views")
    if args.true_surface_orientation and (args.truth_fields or args.lift_views):
        ap.error("--true-surface-orientation replaces the student's surface orientations: not with "
                 "--truth-fields or --lift-views")
    rise_range = tuple(args.rise_range) if args.rise_range else RISE_RANGE
    max_length = MAX_LENGTH if args.max_length is None else args.max_length
    if not max_length > 0.0:
        ap.error(f"--max-length {max_length}: need a positive length")
    if not 0.0 <= rise_range[0] <= rise_range[1] <= 1.0:
        ap.error(f"--rise-range {rise_range[0]} {rise_range[1]}: need 0 <= LO <= HI <= 1")
    setup = None if args.truth_fields else setup_extraction(
        HeadOptions(resolution=args.resolution, checkpoint=args.checkpoint, head_fit=args.head_fit,
                    lift_views=args.lift_views))
    spec = GridSpec(args.resolution, 0.75)
    rows = []
    for seed in parse_seeds(args.seeds):
        heads = SyntheticHeads.from_seed(seed)
        if args.truth_fields:
            grid, _ = sparse_sdf_box(lambda p: heads.sdf(p), spec)
            v, f = marching_cubes(grid.full(), spec.bound)
            with torch.no_grad():
                lab = heads.hair_label(torch.from_numpy(v)[None])[0].numpy()
            ori = heads.orientation(torch.from_numpy(v)[None])[0].detach().numpy()
            head = HeadMesh(v, f, lab, ori, grid)
            scalp = place_head_model(procedural_scalp(), head, args.head_fit, surface=sdf_surface(heads.sdf))
            ex = Extraction(head, hair_surface(v, f, lab, ori), hair_volume(head, scalp), scalp)
        else:
            ex, _ = extract_seed(setup, seed)
            if args.true_hair_labels:
                with torch.no_grad():
                    labels = heads.hair_label(torch.from_numpy(ex.head.vertices)[None])[0].numpy()
                head = dataclasses.replace(ex.head, hair=labels.astype(np.float32))
                relabelled = extraction_from_head(head, setup.scalp, **head_model_options(setup, ex.z))
                relabelled.trigrid, relabelled.z = ex.trigrid, ex.z
                ex = relabelled
        with torch.no_grad():
            true_at_surface = heads.orientation(torch.from_numpy(ex.hair.vertices)[None])[0]
        if args.true_surface_orientation:
            ex.set_hair_orientation(true_at_surface.numpy())
        surface_angle, _ = angle3d_per_point_deg(torch.from_numpy(ex.hair.orientation), true_at_surface)
        g = grow_from_extraction(ex, count=args.strands, seed=seed, rise_range=rise_range, max_length=max_length,
                                 max_divert=args.max_divert,
                                 divert_turn_limit=args.divert_turn_limit)
        if len(g.points) == 0:
            print(json.dumps({"seed": seed, "strands": 0}), flush=True)
            continue
        pts, rise = torch.from_numpy(g.points), torch.from_numpy(g.rise)
        volume, surface = strand_fields(ex)
        fields, field = _field_angles(ex, volume, surface, heads, None if setup is None else setup.model, seed)
        ang, to_field = _angles(pts, rise, heads, field)
        # the bound on any field carried from the surface, at these strands' own points
        ceiling = carried_truth_angle(heads, _segments(pts, rise)[1])
        # the baseline: the same strands before the optimisation (the pipeline is deterministic,
        # so without its iterations it gives the strands the optimisation started from)
        grown = grow_from_extraction(ex, count=args.strands, seed=seed, iterations=0, rise_range=rise_range,
                                     max_length=max_length, max_divert=args.max_divert,
                                     divert_turn_limit=args.divert_turn_limit)
        ang_grown, to_field_grown = _angles(torch.from_numpy(grown.points), rise, heads, field)
        fields["strands_to_their_field_deg"] = round(float(to_field.mean()), 2)
        flat = pts.reshape(-1, 3)
        with torch.no_grad():
            in_extracted = float((volume(flat) < ex.volume.spacing).float().mean())
            head_sdf, hair_sdf = (a[0] for a in heads.sdf_parts(flat[None]))
            in_true = float((torch.maximum(hair_sdf, -head_sdf) < 0.003).float().mean())
            # The points outside the true volume are either inside the true head or past the hair.
            inside_head = head_sdf.reshape(pts.shape[:2]) < -0.003
            in_true_head = float(inside_head.float().mean())
            crossing = float(inside_head.any(1).float().mean())
            along = torch.cat([torch.zeros(len(pts), 1), torch.cumsum((pts[:, 1:] - pts[:, :-1]).norm(dim=-1), 1)], 1)
            crossing_body = float((inside_head & (along > rise[:, None] + 1e-4)).any(1).float().mean())
            # where the points inside the true head lie against the head model the strands were kept
            # out of: about 0 means the model itself lies inside the true head there (its shape or its fit)
            deep = flat[inside_head.reshape(-1)].numpy()
            model_at_deep = (np.quantile(1000 * ex.scalp.head_sdf(deep), [0.1, 0.5, 0.9]).round(2).tolist()
                             if len(deep) else None)
            deep_where = ({"median_xyz": np.median(deep.astype(np.float64), 0).round(3).tolist(),
                           "median_abs_x": round(float(np.median(np.abs(deep[:, 0]))), 3),
                           "true_depth_mm_50_90_max": np.quantile(-1000 * head_sdf.numpy()[inside_head.reshape(-1).numpy()],
                                                                  [0.5, 0.9, 1.0]).round(2).tolist()}
                          if len(deep) else None)
        # true strands from the same roots, projected onto the true scalp
        roots = pts[:, 0].clone()[None]
        for _ in range(8):
            r = roots.detach().requires_grad_(True)
            s = heads.head_sdf(r)
            (gr,) = torch.autograd.grad(s.sum(), r)
            roots = (r - (s / gr.pow(2).sum(-1).clamp_min(1e-9))[..., None] * gr).detach()
        # ... at the same relative height in the hair as ours (the rise over our volume's
        # thickness along the root's normal, as grow_strands measured it), and, as first
        # measured, at a random one (the teacher's own 15-85 % draw)
        ours = torch.from_numpy(g.lengths) - rise
        thick = hair_thickness(volume, torch.from_numpy(g.roots.positions), torch.from_numpy(g.roots.normals))
        frac = (rise / thick.clamp_min(1e-6)).clamp(0.0, 1.0)
        true_pts, true_len, true_stop = trace_strands(heads, roots, n_points=100, fractions=frac[None], reasons=True)
        ratio = (ours / true_len[0].clamp_min(1e-6)).numpy()
        long_enough = true_len[0].numpy() > 0.02
        stop = true_stop[0].numpy()
        stop_share = {name: round(float((stop[long_enough] == i).mean()), 3) for i, name in enumerate(STOP_REASONS)
                      if (stop[long_enough] == i).any()}
        ratio_by_stop = {name: round(float(np.median(ratio[long_enough & (stop == i)])), 3)
                         for i, name in enumerate(STOP_REASONS) if (long_enough & (stop == i)).mean() >= 0.05}
        # path length over the distance from end to end: ours from the end of the rise (``along``:
        # the arclength at each point, as for the crossings)
        start = pts[torch.arange(len(pts)),
                    torch.searchsorted(along, rise[:, None]).squeeze(1).clamp(max=pts.shape[1] - 1)]
        ours_span = (pts[:, -1] - start).norm(dim=-1)
        true_span = (true_pts[0, :, -1] - true_pts[0, :, 0]).norm(dim=-1)
        both = long_enough & (ours_span.numpy() > 0.01) & (true_span.numpy() > 0.01)
        tortuosity = [round(float(np.median((ours / ours_span.clamp_min(1e-6)).numpy()[both])), 3),
                      round(float(np.median((true_len[0] / true_span.clamp_min(1e-6)).numpy()[both])), 3)]
        _, true_len_random = trace_strands(heads, roots, n_points=100)
        ratio_random = (ours / true_len_random[0].clamp_min(1e-6)).numpy()
        long_random = true_len_random[0].numpy() > 0.02
        row = {"seed": seed, "strands": len(g.points), "angle_mean_deg": round(float(ang.mean()), 2),
               "angle_before_optimisation_deg": round(float(ang_grown.mean()), 2),
               "strands_to_their_field_before_optimisation_deg": round(float(to_field_grown.mean()), 2),
               "angle_median_deg": round(float(ang.median()), 2),
               "surface_orientation_angle_deg": round(float(surface_angle.mean()), 2),
               "carried_truth_angle_deg": round(float(ceiling.mean()), 2), **fields,
               "inside_extracted": round(in_extracted, 4), "inside_true": round(in_true, 4),
               "outside_true_in_head": round(in_true_head, 4),
               "outside_true_past_hair": round(1 - in_true - in_true_head, 4),
               "strands_crossing_head": round(crossing, 4), "crossing_past_rise": round(crossing_body, 4),
               "crossing_points_head_model_sdf_mm": model_at_deep, "crossing_points": deep_where,
               "length_ratio_median": round(float(np.median(ratio[long_enough])), 3),
               "length_within_20pct": round(float((np.abs(ratio[long_enough] - 1) <= 0.2).mean()), 3),
               "true_stop_share": stop_share, "length_ratio_median_by_true_stop": ratio_by_stop,
               "tortuosity_ours_true": tortuosity,
               "length_ratio_median_random_depth": round(float(np.median(ratio_random[long_random])), 3),
               "length_within_20pct_random_depth": round(float((np.abs(ratio_random[long_random] - 1) <= 0.2).mean()), 3),
               "seconds": {k: round(v, 2) for k, v in g.timings.items()},
               **({"lift_seconds": round(ex.timings["orientation_lift"], 2), "lift_seen": round(ex.head.stats["lift_seen"], 3)}
                  if "orientation_lift" in ex.timings else {}),
               "optimisation_loss_first_last": [round(g.history[0]["loss"], 4), round(g.history[-1]["loss"], 4)]}
        rows.append(row)
        print(json.dumps(row), flush=True)
        if args.save:
            with open(args.save, "a") as f:
                f.write(json.dumps(row) + "\n")
    _summary(rows, ("exact teacher fields" if args.truth_fields else "student") + (
        "" if args.head_fit == "teacher" else f", the {args.head_fit} fit's head model")
             + f", {args.strands} × 100, {len(rows)} seeds, rising to {rise_range[0]:g}-{rise_range[1]:g} "
             f"of the hair's thickness, at most {max_length:g} long")
    if args.by_curl:
        _by_curl(rows)


def _summary(rows: list[dict], what: str) -> None:
    """The pooled figures of per-seed rows (the means of the seeds' means), then the seeds that
    stand out."""
    if not rows:
        return

    def mean(key: str) -> float:  # rows of older runs may lack a later figure: NaN then
        values = [r[key] for r in rows if key in r]
        return float(np.mean(values)) if values else float("nan")

    def on(key: str) -> str:
        n = sum(key in r for r in rows)
        return "" if n == len(rows) else f" on the {n} seeds whose rows have it"

    grow_s = np.median([r["seconds"]["fields"] + r["seconds"]["roots"] + r["seconds"]["grow"] for r in rows])
    opt_s = np.median([r["seconds"]["optimize"] for r in rows])
    student_head = ("" if "student_head_angle_deg" not in rows[0] else
                    f"; the student's orientation head read there: {mean('student_head_angle_deg'):.1f}°")
    print(f"strands ({what}): median {grow_s + opt_s:.1f} s per head "
          f"(fields + roots + growth {grow_s:.1f} s, optimisation {opt_s:.1f} s = {opt_s / max(grow_s, 1e-9):.1f}x "
          f"the growth); angle to the true field {mean('angle_mean_deg'):.1f}° mean (at the same points the "
          f"true orientation of the surface point above, the best a field carried from the surface can do: "
          f"{mean('carried_truth_angle_deg'):.1f}°; before the optimisation "
          f"{mean('angle_before_optimisation_deg'):.1f}°; the field they follow, inside "
          f"the volume: {mean('field_angle_deg'):.1f}°{student_head}; the strands to that field: "
          f"{mean('strands_to_their_field_deg'):.1f}°, before the optimisation "
          f"{mean('strands_to_their_field_before_optimisation_deg'):.1f}°; the hair surface's orientations, "
          f"which that field is carried from: {mean('surface_orientation_angle_deg'):.1f}°{on('surface_orientation_angle_deg')}); points inside the extracted "
          f"volume {100 * mean('inside_extracted'):.1f} %, inside the true one {100 * mean('inside_true'):.1f} % "
          f"(outside it: {100 * mean('outside_true_in_head'):.1f} % inside the true head, "
          f"{100 * mean('outside_true_past_hair'):.1f} % past the true hair); "
          f"strands entering the true head by > 3 mm {100 * mean('strands_crossing_head'):.2g} % (past their rise "
          f"from the scalp model: {100 * mean('crossing_past_rise'):.1f} %); length vs true strand "
          f"median ratio {mean('length_ratio_median'):.2f}, within 20 %: {100 * mean('length_within_20pct'):.1f} % "
          f"(the true strand started at our strand's relative height in the hair; at the teacher's own random "
          f"height: {mean('length_ratio_median_random_depth'):.2f}, "
          f"{100 * mean('length_within_20pct_random_depth'):.0f} %)")

    angle = np.array([r["angle_mean_deg"] for r in rows])
    lowest = lambda key, n=3: ", ".join(f"{r['seed']} {100 * r[key]:.1f} %" for r in sorted(rows, key=lambda r: r[key])[:n])
    crossing = [f"{r['seed']} {100 * r['strands_crossing_head']:.2g} %" for r in rows if r["strands_crossing_head"] > 0]
    print(f"per seed: angle {angle.min():.1f}-{angle.max():.1f}°, at most 15° on {(angle <= 15).sum()} of {len(rows)}; "
          f"inside the true volume lowest {lowest('inside_true')}; strands crossing the head on "
          f"{len(crossing)} ({', '.join(crossing) or 'none'}); lengths within 20 % lowest {lowest('length_within_20pct')}")


CURL_EDGES = (CURLY_Q_MIN, 0.75)
"""Where ``--by-curl`` splits the seeds, on the quantile of the synthetic teacher's ``curl`` (0
straight, 1 curly): at ``family_of``'s wavy/curly threshold and at 0.75. On the standard set
(stop 52) the angle is 8.9° below the first and 31.6° above the second, where even the exact
surface orientations, carried inward, are 23.7° from the truth."""


def _by_curl(rows: list[dict]) -> None:
    """The summary of the rows in each band of the teacher's curl (:data:`CURL_EDGES`)."""
    from panohair.teachers.synthetic import PARAM_NAMES, params_from_seed

    q = params_from_seed([r["seed"] for r in rows]).quantiles()[:, PARAM_NAMES.index("curl")].tolist()
    bands: list[list[dict]] = [[] for _ in range(len(CURL_EDGES) + 1)]
    for row, c in zip(rows, q):
        bands[bisect.bisect_right(CURL_EDGES, c)].append(row)
    bounds = (0.0, *CURL_EDGES, 1.0)
    for i, band in enumerate(bands):
        if band:
            _summary(band, f"the teacher's curl {bounds[i]:g}-{bounds[i + 1]:g}, {len(band)} seeds")


def _merge(paths: list[str], by_curl: bool = False) -> None:
    """``--merge``: the summary of per-seed rows saved by earlier runs (``--save``, or their printed
    JSON lines), each seed once (a later file's row replaces an earlier one's)."""
    rows: dict[int, dict] = {}
    for path in paths:
        try:
            lines = Path(path).read_text().splitlines()
        except OSError as exc:
            raise SystemExit(f"--merge: {path}: {exc.strerror}") from None
        for number, line in enumerate(lines, 1):
            if line.strip().startswith('{"seed"'):
                try:
                    row = json.loads(line)
                except ValueError:
                    raise SystemExit(f"--merge: {path}, line {number}: not a JSON row") from None
                if row.get("strands"):
                    rows[row["seed"]] = row
    if not rows:
        raise SystemExit(f"--merge: no strand rows in {', '.join(paths)}")
    merged = [rows[k] for k in sorted(rows)]
    _summary(merged, f"merged rows of {len(rows)} seeds, {min(rows)}-{max(rows)}")
    if by_curl:
        _by_curl(merged)


if __name__ == "__main__":
    main()
