"""``panohair eval``: the standard metrics of a student on the standard set.

For every seed and view (geometry/cameras.standard_views) the teacher gives I⁺'s hair mask, the
Gabor map and, for the synthetic teacher, its exact surface and orientation field; the student
renders the same view, finds its surface by the first sign change and reads its hair label and
orientation there. Metrics (eval/metrics.py, one definition): hair IoU, L_proj (pooled), L_tan,
Angle3D and Chamfer (synthetic only). Teacher outputs are cached on disk per (teacher, seed, view
set, resolution), so repeated evaluations only pay for the student. Every seed's row is saved to
``metrics.partial.json`` as it is computed, so an interrupted run started again with the same
arguments goes on from its last finished seed.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from panohair import __version__
from panohair.config import MAX_SEED, EvalConfig
from panohair.devices import resolve_device
from panohair.errors import InputError, require
from panohair.eval.metrics import (
    EvalFigures,
    angle3d_per_point_deg,
    chamfer,
    hair_iou,
    markdown_table,
    projection_error_terms,
    tangential_cosines,
)
from panohair.geometry.cameras import standard_views
from panohair.geometry.projection import project_orientations
from panohair.io.atomic import atomic_path, ensure_dir, write_text
from panohair.io.checkpoints import checkpoint_paths, load_checkpoint, load_state_strict
from panohair.progress import track
from panohair.render.rays import camera_rays
from panohair.render.surface import find_surface
from panohair.render.volume import stratified_depths
from panohair.student.model import Student
from panohair.teachers.synthetic.params import latent_from_seed

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent.parent / "assets" / "student"


MAX_SEED_COUNT = 1_000_000
"""The most seeds one range may name (a million heads is days of generate; more is a typo)."""


def parse_seeds(text: str) -> list[int]:
    """'1000-1099' or '3,5,8' or '7' → sorted seeds; InputError on anything else, on a seed outside
    [0, MAX_SEED] and on more than MAX_SEED_COUNT seeds (checked before a range is expanded, so that
    '0-4294967295' is refused at once instead of filling the memory)."""
    spans: list[tuple[int, int]] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                lo, hi = part.split("-", 1)
                lo, hi = int(lo), int(hi)
                if lo > hi:
                    raise ValueError
                spans.append((lo, hi))
            else:
                spans.append((int(part), int(part)))
    except ValueError:
        raise InputError(f"seed range {text!r} is malformed; use e.g. 1000-1099 or 3,5,8") from None
    if min(lo for lo, _ in spans) < 0 or max(hi for _, hi in spans) > MAX_SEED:
        raise InputError(f"seed range {text!r} must name seeds in [0, {MAX_SEED}]")
    if sum(hi - lo + 1 for lo, hi in spans) > MAX_SEED_COUNT:
        raise InputError(f"seed range {text!r} names more than {MAX_SEED_COUNT:,} seeds")
    return sorted({seed for lo, hi in spans for seed in range(lo, hi + 1)})


def load_student(path: Path | None, device) -> tuple[Student, dict]:
    """A student from a training or exported checkpoint (the shipped one when ``path`` is None)."""
    path = SHIPPED_CHECKPOINT if path is None else Path(path)
    if path == SHIPPED_CHECKPOINT and not path.with_suffix(".json").exists():
        raise InputError("no shipped student checkpoint in this installation yet; pass --checkpoint PATH")
    tensors, meta = load_checkpoint(path, device=device)
    if "student" not in meta:
        raise InputError(f"{path} holds no student configuration")
    model = Student.from_config_dict(meta["student"]).to(device)
    load_state_strict(model, tensors, prefix="student.", source=str(path))
    model.eval()
    return model, meta


def checkpoint_sha256(path: Path | None) -> str:
    """The sha256 of a student checkpoint's tensor file, as its sidecar records it (the shipped
    one when ``path`` is None); :func:`load_student` has verified it by then."""
    _, sidecar = checkpoint_paths(SHIPPED_CHECKPOINT if path is None else path)
    return json.loads(sidecar.read_text())["sha256"]


def _teacher_views(teacher, seed: int, cams: Tensor, resolution: int, cache: Path | None) -> dict[str, Tensor]:
    key = hashlib.sha256(json.dumps([teacher.name, seed, cams.tolist(), resolution, __version__]).encode()).hexdigest()[:16]
    path = None if cache is None else cache / f"{teacher.name}-{seed}-{key}.pt"
    if path is not None and path.exists():
        return torch.load(path, weights_only=True)
    z = latent_from_seed(seed)
    with torch.no_grad():
        r = teacher.render(z.expand(len(cams), -1), cams, resolution, gabor=True)
    out = {"hair": r.hair_mask[:, 0], "gabor_theta": r.gabor.theta, "gabor_confidence": r.gabor.confidence}
    if "surface_points" in r.extras:
        out["surface"] = r.extras["surface_points"][r.extras["hit"]]
    if path is not None:
        with atomic_path(path) as tmp:
            torch.save(out, tmp)
    return out


def first_entry_samples(sdf_fn, origins: Tensor, dirs: Tensor, t: Tensor, block: int = 16) -> Tensor:
    """The SDF (B, R, S) at depths t (B, R, S) along rays origins + t·dirs (B, R, 3) — sdf_fn maps
    points (1, M, 3) to (1, M), one field for every ray, as a student over one tri-grid — as far as
    the first entering pair (s_i > 0 ≥ s_{i+1}) needs: depths are evaluated a block at a time,
    and a ray stops being evaluated once it has entered. The samples it skips are set to +1, which
    cannot make an earlier entering pair, so :func:`panohair.render.surface.find_surface` on the
    result picks the same bracket as on every sample (a head covers about a third of a view, and
    its rays enter within the first third of the depths).
    """
    b, r, s = t.shape
    out = torch.ones(b, r, s, dtype=t.dtype, device=t.device)
    active = torch.ones(b, r, dtype=torch.bool, device=t.device)
    for k0 in range(0, s, block):
        k1 = min(k0 + block, s)
        bi, ri = torch.nonzero(active, as_tuple=True)
        if len(bi) == 0:
            break
        tt = t[bi, ri, k0:k1]  # (A, K)
        pts = origins[bi, ri][:, None] + tt[..., None] * dirs[bi, ri][:, None]
        out[bi, ri, k0:k1] = sdf_fn(pts.reshape(1, -1, 3)).reshape(-1, k1 - k0)
        # the active rays have not entered before sample k0 − 1: only the new pairs can
        new = out[..., max(k0 - 1, 0):k1]
        active = active & ~((new[..., :-1] > 0) & (new[..., 1:] <= 0)).any(-1)
    return out


@torch.no_grad()
def student_views(model: Student, trigrid: Tensor, cams: Tensor, resolution: int, samples: int = 64,
                  refine_steps: int = 4, chunk: int = 16384) -> dict[str, Tensor]:
    """Student surface, labels and orientations seen by each camera (V, 25) at resolution².

    The surface is the first sign change of the student's SDF over ``samples`` evenly spaced
    depths in PanoHead's ray range, refined by ``refine_steps`` false-position steps
    (render/surface.find_surface) — only the SDF head runs along the rays, which is what makes this
    several times cheaper than a volume render, and a ray's depths past its first entry are not
    evaluated (:func:`first_entry_samples`). Returns hit (V, S²), points (V, S², 3),
    hair_prob (V, S²), orientation (V, S², 3), normal (V, S², 3); the tri-grid (1, …) is shared.
    """
    v = cams.shape[0]
    tg = trigrid.expand(v, *trigrid.shape[1:]).contiguous()
    origins, dirs = camera_rays(cams, resolution)
    hits, points = [], []
    for o, d in zip(origins.split(chunk, 1), dirs.split(chunk, 1)):
        t = stratified_depths(2.25, 3.3, samples, o.shape[:2], None, o.device, o.dtype)
        sdf = first_entry_samples(lambda p: model.sdf(trigrid, p), o, d, t)
        surf = find_surface(lambda p: model.sdf(tg, p), o, d, t, sdf=sdf, refine_steps=refine_steps)
        hits.append(surf.hit)
        points.append(surf.points)
    hit, pts = torch.cat(hits, 1), torch.cat(points, 1)
    _, grad = model.sdf_and_normal(tg, pts)
    hair_prob, orientation = model.hair_and_orientation(tg, pts, normal=grad)
    return {"hit": hit, "points": pts, "hair_prob": hair_prob, "orientation": orientation, "normal": grad}


def evaluate(model: Student, teacher, seeds: list[int], views: int, resolution: int,
             cache: Path | None = None, done: Mapping[int, dict] | None = None,
             on_row: Callable[[list[dict]], None] | None = None) -> tuple[EvalFigures, list[dict]]:
    """The standard metrics over ``seeds`` × ``views``; also per-seed rows, which carry the sums
    and counts the pooled figures are made of (:func:`pooled_figures`), so that runs over
    disjoint seeds merge into the figures one run over all of them gives.

    ``done`` maps seeds to rows an earlier, interrupted run of the same evaluation computed; they
    are taken as they are. ``on_row(rows)`` is called after every newly computed row."""
    synthetic = hasattr(teacher, "heads")
    done = done or {}
    rows = []
    for seed in track(seeds, "evaluating"):
        if seed in done:
            rows.append(done[seed])
            continue
        cams = standard_views(seed, views)
        tv = _teacher_views(teacher, seed, cams, resolution, cache)
        z = latent_from_seed(seed)
        sv = student_views(model, teacher.trigrid(z), cams, resolution)
        s = resolution
        pred_mask = (sv["hit"] & (sv["hair_prob"] > 0.5)).reshape(views, s, s)
        ious, _ = hair_iou(pred_mask.float(), tv["hair"])
        theta, weight = project_orientations(sv["points"], sv["orientation"], cams)
        valid = (sv["hit"] & (weight > 0.05)).reshape(views, s, s)
        es, ec = projection_error_terms(theta.reshape(views, s, s), tv["gabor_theta"], tv["gabor_confidence"],
                                        tv["hair"], valid)
        hair_pts = sv["hit"] & (sv["hair_prob"] > 0.5)
        cos, ok = tangential_cosines(sv["orientation"][hair_pts], sv["normal"][hair_pts])
        row = {"seed": seed, "iou": float(ious.mean()), "l_proj": float(es.sum()) / max(int(ec.sum()), 1),
               "view_ious": [float(v) for v in ious], "proj_sum": float(es.sum()), "proj_count": int(ec.sum()),
               "tan_sum": float(cos[ok].sum()), "tan_count": int(ok.sum())}
        if synthetic:
            heads = teacher.heads(z)
            p = sv["points"][hair_pts][None]
            deg, ok3 = angle3d_per_point_deg(sv["orientation"][hair_pts], heads.orientation(p)[0])
            row.update({"angle_sum": float(deg[ok3].sum()), "angle_count": int(ok3.sum()),
                        "chamfer": chamfer(sv["points"][sv["hit"]], tv["surface"])["chamfer"]})
        rows.append(row)
        if on_row is not None:
            on_row(rows)
    return pooled_figures(rows), rows


ROW_SUMS = ("view_ious", "proj_sum", "proj_count", "tan_sum", "tan_count")
"""What every per-seed row of :func:`evaluate` carries for :func:`pooled_figures`."""


def pooled_figures(rows: list[dict]) -> EvalFigures:
    """The figures of per-seed rows pooled as one run: IoU the mean over all views; L_proj, L_tan
    and Angle3D over all their pixels or points; Chamfer the mean over seeds. Angle3D and Chamfer
    only when every row has them (the synthetic teacher's)."""
    def ratio(key: str) -> float | None:
        count = sum(r[f"{key}_count"] for r in rows)
        return sum(r[f"{key}_sum"] for r in rows) / count if count else None

    synthetic = bool(rows) and all("angle_sum" in r for r in rows)
    views = [v for r in rows for v in r["view_ious"]]
    return EvalFigures(
        iou=float(np.mean(views)) if views else None,
        l_proj=ratio("proj"),
        l_tan=ratio("tan"),
        angle3d=ratio("angle") if synthetic else None,
        chamfer=float(np.mean([r["chamfer"] for r in rows])) if synthetic else None,
    )


def merge_reports(paths: list[Path]) -> dict:
    """One report from ``metrics.json`` files of runs over disjoint seeds with the same checkpoint,
    views and resolution: their per-seed rows, pooled (InputError naming the file otherwise)."""
    reports, seen = [], {}
    for path in paths:
        path = Path(path)
        require(path.is_file(), f"--merge: {path} does not exist")
        try:
            report = json.loads(path.read_text())
            rows, config = report["per_seed"], report["config"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
            raise InputError(f"--merge: {path} is not an eval metrics.json ({exc.__class__.__name__})") from None
        require(isinstance(config, dict), f"--merge: {path} is not an eval metrics.json (its config is not a mapping)")
        require(isinstance(rows, list) and all(isinstance(r, dict) and all(k in r for k in ("seed", *ROW_SUMS))
                                               for r in rows),
                f"--merge: {path}'s per-seed rows lack the sums and counts to pool (re-run eval on its seeds)")
        for r in rows:
            require(r["seed"] not in seen, f"--merge: seed {r['seed']} is in both {seen.get(r['seed'])} and {path}")
            seen[r["seed"]] = path
        reports.append((path, report))
    first = reports[0][1]
    for path, report in reports[1:]:
        for key in ("checkpoint", "views", "resolution"):
            require(report["config"].get(key) == first["config"].get(key),
                    f"--merge: {path} has {key} {report['config'].get(key)}, not {first['config'].get(key)}")
        require(report.get("checkpoint_step") == first.get("checkpoint_step"),
                f"--merge: {path} evaluated checkpoint step {report.get('checkpoint_step')}, not {first.get('checkpoint_step')}")
    # The checkpoint's bytes, where recorded: a path (or the default, recorded as None) names
    # different students over time, so it alone does not tell two students apart.
    digests = {rep["checkpoint_sha256"] for _, rep in reports if rep.get("checkpoint_sha256")}
    require(len(digests) <= 1, "--merge: the reports evaluated different checkpoints (sha256 "
            + ", ".join(sorted(d[:12] for d in digests)) + ")")
    rows = sorted((r for _, rep in reports for r in rep["per_seed"]), key=lambda r: r["seed"])
    config = dict(first["config"], seeds=",".join(rep["config"].get("seeds", "?") for _, rep in reports))
    return {"command": "eval", "config": config, "checkpoint_step": first.get("checkpoint_step"),
            "checkpoint_sha256": next(iter(digests), None),
            "figures": pooled_figures(rows).to_dict(), "merged": [str(p) for p in paths],
            "seconds": round(sum(rep.get("seconds", 0.0) for _, rep in reports), 2), "per_seed": rows}


ABLATIONS = (
    # (name, multi-view L_proj, L_tan) in the paper's table order (tab:ablloss)
    ("Multi-view, L_tan", True, True),
    ("Multi-view, no L_tan", True, False),
    ("Single-view, L_tan", False, True),
    ("Single-view, no L_tan", False, False),
)


def ablation_table(results: Mapping[str, EvalFigures]) -> str:
    """The paper's ablation table (tab:ablloss): one row per setting, L_tan and L_proj (rad)."""
    lines = ["| Loss | L_tan used | L_proj | L_tan ↓ | L_proj (rad) ↓ |", "|:--|:-:|:-:|--:|--:|"]
    for name, multi, tangential in ABLATIONS:
        f = results.get(name)
        if f is None:
            continue
        fmt = lambda v: "–" if v is None else f"{v:.3f}"
        lines.append(f"| {'Multi-view' if multi else 'Single-view'} | {'✓' if tangential else '✗'} | ✓ | "
                     f"{fmt(f.l_tan)} | {fmt(f.l_proj)} |")
    return "\n".join(lines) + "\n"


def run_ablation(cfg: EvalConfig, seeds: list[int], device, cache: Path, out: Path, teacher=None,
                 train_overrides: Mapping | None = None) -> dict:
    """Train the four ablation settings at ``cfg.ablation_steps`` each (the shipped training
    configuration otherwise, or ``train_overrides``) and evaluate them."""
    from dataclasses import replace

    from panohair.config import TrainConfig
    from panohair.teachers.synthetic.teacher import SyntheticTeacher
    from panohair.train.trainer import Trainer

    teacher = SyntheticTeacher(device=device) if teacher is None else teacher
    results, report = {}, {"command": "eval --ablation", "config": {k: str(v) for k, v in asdict(cfg).items()},
                           "settings": {}}
    # The geometry warm-up has no orientation term, so it is the same for all four settings: it
    # runs once (DIR/ablation/warmup) and each setting starts from a copy of its checkpoint.
    base = replace(TrainConfig(out=out / "ablation" / "warmup", seed=cfg.ablation_seed, device=str(device),
                               steps_per_latent=cfg.ablation_steps_per_latent),
                   **dict(train_overrides or {}))
    warm = None
    if base.warmup_steps > 0:
        wcfg = replace(base, steps=base.warmup_steps, checkpoint_every=max(base.warmup_steps // 4, 1),
                       resume=(out / "ablation" / "warmup" / "checkpoint.json").exists())
        Trainer(wcfg, teacher=teacher).run()
        warm = out / "ablation" / "warmup" / "checkpoint"
    for name, multi, tangential in ABLATIONS:
        slug = name.lower().replace(", ", "_").replace(" ", "_").replace("-", "_")
        folder = out / "ablation" / slug
        if warm is not None and not (folder / "checkpoint.json").exists():
            ensure_dir(folder)
            for suffix in (".safetensors", ".json"):
                shutil.copyfile(warm.with_suffix(suffix), folder / ("checkpoint" + suffix))
        tcfg = replace(base, out=folder, steps=base.warmup_steps + cfg.ablation_steps, single_view=not multi,
                       tangential=tangential, checkpoint_every=max(cfg.ablation_steps // 4, 1),
                       resume=(folder / "checkpoint.json").exists())
        t0 = time.perf_counter()
        trainer = Trainer(tcfg, teacher=teacher)
        trainer.run()
        t_train = time.perf_counter() - t0
        figures, _ = evaluate(trainer.model.eval(), teacher, seeds, cfg.views, cfg.resolution, cache)
        results[name] = figures
        report["settings"][name] = {"figures": figures.to_dict(), "train_seconds": round(t_train, 1),
                                    "steps": cfg.ablation_steps}
    table = ablation_table(results)
    write_text(out / "ablation.json", json.dumps(report, indent=2))
    write_text(out / "ablation.md", table)
    print(table)
    return report


def run(cfg: EvalConfig) -> dict:
    """``panohair eval``: write ``metrics.json`` and ``metrics.md`` to cfg.out (with ``--ablation``:
    train and evaluate the paper's four loss settings, ``ablation.json`` and ``ablation.md``)."""
    require(64 <= cfg.resolution <= 1024, f"resolution {cfg.resolution} is out of range [64, 1024]")
    require(1 <= cfg.views <= 64, f"views {cfg.views} is out of range [1, 64]")
    require(cfg.ablation_steps >= 1, f"--ablation-steps {cfg.ablation_steps} must be at least 1")
    require(cfg.ablation_steps_per_latent >= 1,
            f"--ablation-steps-per-latent {cfg.ablation_steps_per_latent} must be at least 1")
    require(not (cfg.merge and cfg.ablation), "--merge and --ablation cannot be combined")
    if cfg.merge:
        report = merge_reports(list(cfg.merge))
        report["config"]["out"] = str(cfg.out)  # the merge's own folder, not the first shard's
        return _write_report(ensure_dir(cfg.out), report, EvalFigures.from_dict(report["figures"]))
    seeds = parse_seeds(cfg.seeds)
    device = resolve_device(cfg.device)
    cache_root = Path(cfg.cache) if cfg.cache else Path(os.environ.get("PANOHAIR_CACHE", Path.home() / ".cache" / "panohair"))
    if cfg.ablation:
        return run_ablation(cfg, seeds, device, ensure_dir(cache_root / "eval"), ensure_dir(cfg.out))
    model, meta = load_student(cfg.checkpoint, device)  # a bad checkpoint fails before anything is written
    from panohair.teachers.synthetic.teacher import SyntheticTeacher

    teacher = SyntheticTeacher(device=device)
    out, cache = ensure_dir(cfg.out), ensure_dir(cache_root / "eval")
    identity = {"checkpoint": str(cfg.checkpoint), "checkpoint_step": meta.get("step"),
                "checkpoint_sha256": checkpoint_sha256(cfg.checkpoint), "views": cfg.views,
                "resolution": cfg.resolution, "version": __version__}
    partial = out / PARTIAL_NAME
    done = resumable_rows(partial, identity, seeds)
    if done:
        print(f"eval: resuming with {len(done)} of {len(seeds)} seeds from {partial}")
    t0 = time.perf_counter()
    figures, rows = evaluate(model, teacher, seeds, cfg.views, cfg.resolution, cache, done=done,
                             on_row=lambda rows: write_text(partial, json.dumps({**identity, "per_seed": rows})))
    report = {"command": "eval", "config": {k: str(v) for k, v in asdict(cfg).items()},
              "checkpoint_step": meta.get("step"), "checkpoint_sha256": identity["checkpoint_sha256"],
              "figures": figures.to_dict(), "seconds": round(time.perf_counter() - t0, 2),
              "resumed_seeds": sorted(done), "per_seed": rows}
    report = _write_report(out, report, figures)
    partial.unlink(missing_ok=True)
    return report


PARTIAL_NAME = "metrics.partial.json"


def resumable_rows(path: Path, identity: dict, seeds: list[int]) -> dict[int, dict]:
    """The rows of ``seeds`` in an interrupted run's ``metrics.partial.json`` at ``path`` (eval
    rewrites it after every seed), when that run evaluated the same checkpoint (path, step and
    sha256), views, resolution and panohair version; an empty dict otherwise, or for a file that
    does not parse (it is overwritten by this run's first row)."""
    if not path.is_file():
        return {}
    try:
        saved = json.loads(path.read_text())
        same = all(saved.get(k) == v for k, v in identity.items())
        rows = {int(r["seed"]): r for r in saved["per_seed"] if all(k in r for k in ("seed", *ROW_SUMS))}
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError, AttributeError):
        return {}
    return {s: rows[s] for s in seeds if s in rows} if same else {}


def _write_report(out: Path, report: dict, figures: EvalFigures) -> dict:
    write_text(out / "metrics.json", json.dumps(report, indent=2))
    write_text(out / "metrics.md", markdown_table({"student": figures}) + "\n")
    print(markdown_table({"student": figures}))
    return report
