"""Extraction → strands: roots, growth, optimisation; ``panohair grow`` writes the strand files.

Reuses :func:`panohair.extract.pipeline.extract_latent` for the head, hair surface and hair volume,
then builds the fields strands need from them (the hair volume G_h, the orientation field carried
from the hair surface, the head SDF for "near the outer surface"), and runs
:mod:`panohair.strands.roots`, :mod:`panohair.strands.grow`, :mod:`panohair.strands.optimize`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from panohair.extract.pipeline import Extraction
from panohair.strands.fields import GridField, orientation_field
from panohair.strands.grow import grow_strands
from panohair.strands.optimize import optimize_strands
from panohair.strands.roots import Roots, sample_roots

__all__ = ["GrownStrands", "strand_fields", "grow_from_extraction"]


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
    """(G_h, head SDF) on the hair volume's crop, as torch grid fields."""
    vol = ex.volume
    volume = GridField.from_numpy(vol.field, vol.origin, vol.spacing)
    start = vol.stats["crop_start"]
    shape = vol.field.shape
    crop = tuple(slice(a, a + n) for a, n in zip(start, shape))
    surface = GridField.from_numpy(np.abs(ex.head.sdf[crop]), vol.origin, vol.spacing)
    return volume, surface


def grow_from_extraction(ex: Extraction, count: int = 10_000, n_points: int = 100, seed: int = 0,
                         iterations: int = 40, progress=None) -> GrownStrands:
    """Strands for one extraction (empty when it has no hair volume)."""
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
                                orient, surface, n_points=n_points, seed=seed)
    timings["grow"] = time.perf_counter() - t
    t = time.perf_counter()
    pts, history = optimize_strands(pts, volume, orient, surface, iterations=iterations, progress=progress)
    timings["optimize"] = time.perf_counter() - t
    lengths = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1).sum(-1)
    return GrownStrands(pts.numpy(), roots, lengths.numpy(), rise.numpy(), timings, history)
