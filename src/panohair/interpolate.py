"""``panohair interpolate``: hairstyles along the straight line between two latents.

For each of ``steps`` points z_t = (1 − t)·z_A + t·z_B, t evenly spaced in [0, 1] (the paper's
linearly interpolated latent space), the full extraction and strand growth run, each step's files
go to DIR/step_KK/, and DIR/contact_sheet.png shows one column per step and one row each for the
teacher image, the hair mask on the head, the hair volume and the strands (like the paper's
interpolation figure). DIR/report.json holds per-step counts and timings.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict

import numpy as np
import torch

from panohair.config import InterpolateConfig
from panohair.errors import require
from panohair.extract.pipeline import extract_z, setup_extraction, write_extraction
from panohair.io.atomic import ensure_dir, write_text
from panohair.io.images import contact_sheet, save_png
from panohair.progress import progress_bar
from panohair.strands.pipeline import (
    check_strand_options,
    grow_from_extraction,
    write_strand_files,
)

__all__ = ["interpolated_latents", "run"]


def interpolated_latents(z_a: torch.Tensor, z_b: torch.Tensor, steps: int) -> torch.Tensor:
    """(steps, 512) latents on the segment from z_a (1, 512) to z_b (1, 512), ends included."""
    t = torch.linspace(0.0, 1.0, steps, dtype=z_a.dtype)[:, None]
    return (1 - t) * z_a + t * z_b


def run(cfg: InterpolateConfig) -> None:
    """``panohair interpolate``."""
    from panohair.generate import HAIR_COLOUR, teacher_image
    from panohair.teachers.registry import seed_latent
    from panohair.viewer.previews import preview_cameras, render_mesh, render_strands

    require(len(cfg.seeds) == 2, f"--seeds needs two seeds A B, got {len(cfg.seeds)}")
    require(2 <= cfg.steps <= 64, f"--steps {cfg.steps} is out of range [2, 64]")
    check_strand_options(cfg)
    out = ensure_dir(cfg.out)
    setup = setup_extraction(cfg)
    zs = interpolated_latents(seed_latent(setup.teacher, cfg.seeds[0]), seed_latent(setup.teacher, cfg.seeds[1]),
                              cfg.steps)
    cam = preview_cameras(8)[1]  # a three-quarter view
    rows: dict[str, list] = {"teacher": [], "hair_mask": [], "hair_volume": [], "strands": []}
    steps = []
    with progress_bar() as bar:
        task = bar.add_task("interpolate", total=cfg.steps, status="")
        for k, z in enumerate(zs):
            t0 = time.perf_counter()
            ex, timings = extract_z(setup, z[None])
            grown = grow_from_extraction(ex, count=cfg.strands, n_points=cfg.points, seed=k)
            folder = ensure_dir(out / f"step_{k:02d}")
            counts = write_extraction(ex, folder)
            files = write_strand_files(grown, folder) if len(grown.points) else []
            s = cfg.preview_resolution
            with torch.no_grad():
                rows["teacher"].append(teacher_image(setup.teacher, z[None].to(setup.device), cam[None], s)[0])
            head = ex.head
            mask = np.where((head.hair >= 0.5)[:, None], HAIR_COLOUR, np.float32(0.8)).astype(np.float32)
            rows["hair_mask"].append(render_mesh(head.vertices, head.faces, cam, s, colours=mask))
            rows["hair_volume"].append(render_mesh(ex.volume.vertices, ex.volume.faces, cam, s,
                                                   colours=np.tile(HAIR_COLOUR, (len(ex.volume.vertices), 1))))
            rows["strands"].append(render_strands(grown.points, cam, s, head=(ex.scalp.vertices, ex.scalp.faces)))
            steps.append({"step": k, "t": round(k / (cfg.steps - 1), 4), "files": files, "strands": len(grown.points),
                          "seconds": round(time.perf_counter() - t0, 2), **counts})
            bar.update(task, completed=k + 1, status=f"step {k + 1}/{cfg.steps}")
    tiles = [im for name in rows for im in rows[name]]
    save_png(out / "contact_sheet.png", contact_sheet(tiles, cfg.steps))
    report = {"seeds": list(cfg.seeds), "settings": {k: str(v) for k, v in asdict(cfg).items()},
              "rows": list(rows), "steps": steps}
    write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    print(json.dumps({"out": str(out), "steps": cfg.steps, "contact_sheet": str(out / "contact_sheet.png")}))
