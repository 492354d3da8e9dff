"""Extraction → strands: roots, growth, optimisation; ``panohair grow`` writes the strand files.

Reuses :func:`panohair.extract.pipeline.extract_latent` for the head, hair surface and hair volume,
then builds the fields strands need from them (the hair volume G_h, the orientation field carried
from the hair surface, the distance to the head-and-hair surface for "near the outer surface"),
and runs :mod:`panohair.strands.roots`, :mod:`panohair.strands.grow`, :mod:`panohair.strands.optimize`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from panohair.extract.pipeline import Extraction
from panohair.strands.fields import GridField, orientation_field, surface_distance
from panohair.strands.grow import MAX_LENGTH, RISE_RANGE, grow_strands
from panohair.strands.optimize import optimize_strands
from panohair.strands.roots import Roots, sample_roots

__all__ = ["GrownStrands", "grow_from_extraction", "run", "strand_fields", "strand_file_object", "write_strand_files"]

STRAND_FILES = ("strands.hair", "strands.usdc", "strands.ply")
"""What ``grow`` and ``generate`` write: Cem Yuksel's .hair, USD BasisCurves, PLY polylines."""


@dataclass
class GrownStrands:
    """points (R, L, 3) float32 root → tip, roots (Roots), lengths (R,), rise (R,) the length of
    the first part (up from the scalp, before the strand follows the field), timings, loss history."""

    points: np.ndarray
    roots: Roots
    lengths: np.ndarray
    rise: np.ndarray
    timings: dict = field(default_factory=dict)
    history: list = field(default_factory=list)


def strand_fields(ex: Extraction) -> tuple[GridField, GridField]:
    """(G_h, the distance to the head-and-hair surface) on the hair volume's crop, as torch grid
    fields (the distance by :func:`surface_distance`: the student's SDF is not one)."""
    vol = ex.volume
    volume = GridField.from_numpy(vol.field, vol.origin, vol.spacing)
    start = vol.stats["crop_start"]
    shape = vol.field.shape
    sdf = ex.head.sdf.crop(start, [a + n for a, n in zip(start, shape)])
    surface = GridField.from_numpy(surface_distance(sdf, vol.spacing), vol.origin, vol.spacing)
    return volume, surface


def grow_from_extraction(ex: Extraction, count: int = 10_000, n_points: int = 100, seed: int = 0,
                         iterations: int = 40, progress=None,
                         rise_range: tuple[float, float] = RISE_RANGE,
                         max_length: float = MAX_LENGTH, max_divert: float | None = None,
                         divert_turn_limit: float | None = None) -> GrownStrands:
    """Strands for one extraction (empty when it has no hair volume); ``rise_range`` and
    ``max_length``: see :data:`panohair.strands.grow.RISE_RANGE`, :data:`~panohair.strands.grow.MAX_LENGTH`;
    ``max_divert``, ``divert_turn_limit``: :func:`~panohair.strands.grow.grow_strands`."""
    timings: dict[str, float] = {}
    if len(ex.volume.faces) == 0 or len(ex.hair.vertices) == 0:
        empty = np.zeros((0, n_points, 3), np.float32)
        roots = Roots(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, np.int64),
                      np.zeros((0, 2), np.float32))
        return GrownStrands(empty, roots, np.zeros(0, np.float32), np.zeros(0, np.float32), timings)
    t = time.perf_counter()
    volume, surface = strand_fields(ex)
    orient = orientation_field(ex.hair.vertices, ex.hair.orientation, volume)
    timings["fields"] = time.perf_counter() - t
    t = time.perf_counter()
    roots = sample_roots(ex.scalp, volume, count, seed=seed)
    timings["roots"] = time.perf_counter() - t
    t = time.perf_counter()
    pts, lengths, rise = grow_strands(torch.from_numpy(roots.positions), torch.from_numpy(roots.normals), volume,
                                      orient, surface, n_points=n_points, seed=seed, rise_range=rise_range,
                                      max_length=max_length, max_divert=max_divert,
                                      divert_turn_limit=divert_turn_limit)
    timings["grow"] = time.perf_counter() - t
    t = time.perf_counter()
    pts, history = optimize_strands(pts, volume, orient, surface, iterations=iterations, progress=progress)
    timings["optimize"] = time.perf_counter() - t
    lengths = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1).sum(-1)
    return GrownStrands(pts.numpy(), roots, lengths.numpy(), rise.numpy(), timings, history)


def check_strand_options(opts) -> None:
    """InputError unless opts.strands ∈ [1, 100000] and opts.points ∈ [2, 1000]."""
    from panohair.errors import require

    require(1 <= opts.strands <= 100_000, f"--strands {opts.strands} is out of range [1, 100000]")
    require(2 <= opts.points <= 1000, f"--points {opts.points} is out of range [2, 1000]")


def strand_file_object(grown: GrownStrands, root_width: float | None = None, tip_share: float = 0.3):
    """:class:`panohair.io.strands.Strands` of grown strands, widths tapering from the root (full
    width, default a physical 80 µm) to ``tip_share`` of it at the tip, one colour per strand
    (a neutral brown; the student's colour is not sampled)."""
    from panohair.io.strands import DEFAULT_STRAND_WIDTH, Strands

    w0 = DEFAULT_STRAND_WIDTH if root_width is None else root_width
    r, n, _ = grown.points.shape
    taper = np.linspace(1.0, tip_share, max(n, 1), dtype=np.float32)
    widths = np.broadcast_to(w0 * taper, (r, n)).astype(np.float32)
    colors = np.broadcast_to(np.array([0.23, 0.15, 0.09], np.float32), (r, 3)).copy()
    return Strands.from_array(grown.points.astype(np.float32), widths=widths, colors=colors)


def write_strand_files(grown: GrownStrands, out) -> list[str]:
    """Write :data:`STRAND_FILES` into ``out`` (atomically); returns their names."""
    from pathlib import Path

    from panohair.io.strands import write_strands

    strands = strand_file_object(grown)
    for name in STRAND_FILES:
        write_strands(Path(out) / name, strands)
    return list(STRAND_FILES)


def run(cfg) -> None:
    """``panohair grow``: extraction, then strands; writes the meshes, the strand files and
    report.json."""
    import json
    from dataclasses import asdict
    from pathlib import Path

    from panohair.extract.pipeline import (
        extract_seed,
        setup_extraction,
        write_extraction,
    )
    from panohair.io.atomic import ensure_dir, write_text
    from panohair.progress import progress_bar

    check_strand_options(cfg)
    ensure_dir(Path(cfg.out))  # a bad --out fails before the work, not after it
    setup = setup_extraction(cfg)
    with progress_bar() as bar:
        task = bar.add_task("grow", total=3, status="extracting")
        ex, extract_timings = extract_seed(setup, cfg.seed)
        bar.update(task, completed=1, status="strands")
        grown = grow_from_extraction(ex, count=cfg.strands, n_points=cfg.points, seed=cfg.seed,
                                     progress=lambda i, n: bar.update(task, status=f"strands: optimising {i}/{n}"))
        bar.update(task, completed=2, status="writing")
        counts = write_extraction(ex, cfg.out)
        files = write_strand_files(grown, cfg.out) if len(grown.points) else []
        bar.update(task, completed=3, status="done")
    report = {"seed": cfg.seed, "settings": {k: str(v) for k, v in asdict(cfg).items()},
              "timings_seconds": {k: round(v, 3) for k, v in
                                  {"setup": setup.seconds, **extract_timings, **grown.timings}.items()},
              "strands": {"count": len(grown.points), "points_per_strand": cfg.points, "files": files,
                          "length_median": float(np.median(grown.lengths)) if len(grown.lengths) else 0.0},
              **counts}
    write_text(Path(cfg.out) / "report.json", json.dumps(report, indent=2) + "\n")
    print(json.dumps({"out": str(cfg.out), "strands": len(grown.points), "files": files}))
