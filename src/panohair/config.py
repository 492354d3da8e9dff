"""Typed configs, one dataclass per command. Defaults live here and only here.

Each field's docstring is its ``--help`` text (tyro reads them). Library functions take these
configs (or plain arguments); the CLI builds them from the command line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass
class AnalyticPreviewConfig:
    """Render an analytic head-like SDF with a striped texture through the rendering core, run the
    Gabor filter on it and write PNGs and a report. The foundation's end-to-end check: cameras,
    volume rendering, first-sign-change surface, Plücker projection and Gabor orientation maps."""

    out: Path = Path("out/preview")
    """Output folder (created; existing files in it are replaced)."""
    views: int = 3
    """Number of overlapping views (each overlaps the first by more than 70 %)."""
    resolution: int = 256
    """Image size in pixels (square), 32 to 1024."""
    seed: int = 0
    """Seed of the view sampler."""
    device: str = "cpu"
    """Torch device, e.g. cpu or cuda."""
