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


@dataclass
class TeacherRenderConfig:
    """Render a synthetic-teacher head: images, masks, true and Gabor orientation maps as PNGs,
    and its exact truth (head mesh, hair volume, orientation on the hair surface) in DIR/truth/."""

    seed: int = 0
    """Latent seed (z ~ N(0, I) drawn from this seed)."""
    views: int = 4
    """Number of views, yaw spread evenly over 360° starting frontal."""
    out: Path = Path("out/teacher")
    """Output folder."""
    resolution: int = 512
    """Image size in pixels (square), 64 to 1024."""
    pitch: float = -0.15
    """Pitch offset of every view, radians (negative: camera above the head)."""
    truth_resolution: int = 256
    """Grid size of the exact truth meshes (64 to 512)."""
    device: str = "cpu"
    """Torch device, e.g. cpu or cuda."""
