"""``panohair generate``: the main job. Latent → head, hair surface, hair volume, strands, previews.

Writes DIR/head.ply, hair_surface.ply, hair_volume.ply (extract), strands.hair, strands.usdc,
strands.ply (grow), previews/*.png and report.json (timings per stage, counts, settings).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from panohair.config import GenerateConfig
from panohair.errors import require
from panohair.extract.pipeline import (
    Extraction,
    extract_z,
    scalp_report,
    setup_extraction,
    write_extraction,
)
from panohair.io.atomic import ensure_dir, write_text
from panohair.io.images import contact_sheet, save_png
from panohair.progress import progress_bar
from panohair.strands.pipeline import (
    GrownStrands,
    check_strand_options,
    grow_from_extraction,
    write_strand_files,
)

__all__ = ["batch_shard", "generate_latent", "run", "write_previews"]

HAIR_COLOUR = np.array([0.55, 0.33, 0.18], np.float32)


def teacher_image(teacher, z: torch.Tensor, cams: torch.Tensor, resolution: int) -> torch.Tensor:
    """The teacher's image (V, 3, S, S) in [0, 1] of z (1, 512) from cams (V, 25) — PanoHead's
    synthesis directly (its render() also needs a hair segmenter, which previews do not)."""
    import torch.nn.functional as F

    zz = z.expand(len(cams), -1)
    with torch.no_grad():
        if hasattr(teacher, "images"):
            img = ((teacher.images(zz, cams)["image"] + 1) / 2).clamp(0, 1)
            return F.interpolate(img, size=(resolution, resolution), mode="area")
        return teacher.render(zz, cams, resolution, gabor=False).image


def write_previews(ex: Extraction, grown: GrownStrands, teacher, model, out: Path, resolution: int = 256,
                   views: int = 4) -> list[str]:
    """PNG contact sheets (one row of ``views`` views each) in out/previews; returns their names."""
    from panohair.geometry.projection import with_legend
    from panohair.viewer.previews import (
        mesh_splat,
        orientation_colours,
        preview_cameras,
        render_mesh,
        render_strands,
    )

    folder = ensure_dir(Path(out) / "previews")
    cams = preview_cameras(views)
    head = ex.head
    with torch.no_grad():
        teacher_imgs = teacher_image(teacher, ex.z, cams, resolution)
        rgb = model.sdf_and_rgb(ex.trigrid, torch.from_numpy(head.vertices)[None].to(ex.trigrid))[1][0].cpu().numpy()
    hair = head.hair >= 0.5
    mask_col = np.where(hair[:, None], HAIR_COLOUR, np.float32(0.8)).astype(np.float32)
    volume_col = np.tile(HAIR_COLOUR, (len(ex.volume.vertices), 1))
    sheets: dict[str, list] = {name: [] for name in (
        "teacher.png", "student_views.png", "hair_mask.png", "orientation.png", "head_mesh.png",
        "hair_volume.png", "strands.png")}
    for i, c in enumerate(cams):
        sheets["teacher.png"].append(teacher_imgs[i])
        drawn = mesh_splat(head.vertices, head.faces, c, resolution)  # one splat, four colourings
        sheets["student_views.png"].append(drawn.image(rgb))
        sheets["hair_mask.png"].append(drawn.image(mask_col))
        sheets["orientation.png"].append(with_legend(torch.from_numpy(
            drawn.image(orientation_colours(head.vertices, head.orientation, c, head.hair)))).numpy())
        sheets["head_mesh.png"].append(drawn.image())
        sheets["hair_volume.png"].append(render_mesh(ex.volume.vertices, ex.volume.faces, c, resolution, colours=volume_col))
        sheets["strands.png"].append(render_strands(grown.points, c, resolution, head=(ex.scalp.vertices, ex.scalp.faces)))
    for name, tiles in sheets.items():
        save_png(folder / name, contact_sheet(tiles, views))
    return [f"previews/{n}" for n in sheets]


def generate_latent(setup, z: torch.Tensor, out: Path, strands: int, points: int, seed: int,
                    preview_resolution: int, bar=None) -> dict:
    """Everything ``generate`` writes, for latent z (1, 512) with setup's teacher and student.
    Returns the report (without settings); ``bar`` a (progress, task) pair advanced 4 steps."""
    def advance(status: str) -> None:
        if bar is not None:
            bar[0].update(bar[1], advance=1, status=status)

    ex, timings = extract_z(setup, z)
    advance("strands")
    grown = grow_from_extraction(ex, count=strands, n_points=points, seed=seed,
                                 progress=None if bar is None else
                                 lambda i, n: bar[0].update(bar[1], status=f"strands: optimising {i}/{n}"))
    timings.update(grown.timings)
    advance("writing meshes and strands")
    t = time.perf_counter()
    counts = write_extraction(ex, out)
    files = write_strand_files(grown, out) if len(grown.points) else []
    timings["write"] = time.perf_counter() - t
    advance("previews")
    t = time.perf_counter()
    previews = write_previews(ex, grown, setup.teacher, setup.model, out, preview_resolution)
    timings["previews"] = time.perf_counter() - t
    advance("done")
    return {"scalp": scalp_report(ex.scalp),
            "timings_seconds": {"setup": round(setup.seconds, 3), **{k: round(v, 3) for k, v in timings.items()}},
            "strands": {"count": len(grown.points), "points_per_strand": points, "files": files,
                        "length_median": float(np.median(grown.lengths)) if len(grown.lengths) else 0.0},
            "previews": previews, **counts}


def _check(cfg: GenerateConfig) -> None:
    check_strand_options(cfg)
    require(64 <= cfg.preview_resolution <= 1024, f"--preview-resolution {cfg.preview_resolution} is out of range [64, 1024]")


def _generate_one(setup, cfg: GenerateConfig, seed: int, out: Path, bar, task) -> dict:
    from panohair.teachers.registry import seed_latent

    ensure_dir(out)
    t_all = time.perf_counter()
    body = generate_latent(setup, seed_latent(setup.teacher, seed), out, cfg.strands, cfg.points, seed,
                           cfg.preview_resolution, bar=(bar, task))
    report = {"seed": seed, "settings": {k: str(v) for k, v in asdict(cfg).items()}, **body,
              "total_seconds": round(time.perf_counter() - t_all + setup.seconds, 3)}
    write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    return report


def batch_shard(seeds: list[int], rank: int, world: int) -> list[int]:
    """The seeds process ``rank`` of ``world`` generates: every world-th from its rank on."""
    return seeds[rank::world]


def run(cfg: GenerateConfig) -> None:
    """``panohair generate`` (one seed, or a batch with --seeds, sharded under torchrun)."""
    import os

    from panohair.eval.evaluate import parse_seeds

    _check(cfg)
    seeds = parse_seeds(cfg.seeds) if cfg.seeds is not None else None
    ensure_dir(cfg.out)
    setup = setup_extraction(cfg)
    if seeds is None:
        with progress_bar() as bar:
            task = bar.add_task("generate", total=4, status="head and hair volume")
            report = _generate_one(setup, cfg, cfg.seed, Path(cfg.out), bar, task)
        print(json.dumps({"out": str(cfg.out), "total_seconds": report["total_seconds"],
                          "strands": report["strands"]["count"]}))
        return
    rank, world = int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
    mine = batch_shard(seeds, rank, world)
    done, skipped, t0 = [], [], time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task(f"generate (process {rank + 1}/{world})", total=4 * len(mine), status="")
        for seed in mine:
            folder = Path(cfg.out) / f"seed_{seed:04d}"
            if (folder / "report.json").exists():
                skipped.append(seed)
                bar.update(task, advance=4)
                continue
            bar.update(task, status=f"seed {seed}")
            _generate_one(setup, cfg, seed, folder, bar, task)
            done.append(seed)
    summary = {"rank": rank, "world": world, "seeds": mine, "generated": done, "skipped_existing": skipped,
               "seconds": round(time.perf_counter() - t0 + setup.seconds, 3)}
    write_text(Path(cfg.out) / f"batch_rank{rank}.json", json.dumps(summary, indent=2) + "\n")
    print(json.dumps({"out": str(cfg.out), "rank": rank, "generated": len(done), "skipped": len(skipped),
                      "seconds": summary["seconds"]}))
