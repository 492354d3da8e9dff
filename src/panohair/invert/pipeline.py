"""``panohair invert``: a photo → pivot latent + tuned generator → the full generate pipeline.

Writes, in DIR: input.png (the photo as inverted: cropped, resized), reconstruction.png (photo |
render of the pivot from the photo's camera), latent.safetensors (+ .json: the pivot z, the
camera, where it came from), generator_tuned.safetensors (+ .json: the fine-tuned generator
weights), novel_views.png (the tuned teacher at yaw 0°, 90°, 180°, 270°), hair_mask.png (its hair
masks there), orientation.png (its 2D orientation maps, Gabor of the renders, hair only),
loss_curves.png, then everything ``generate`` writes for the pivot, and report.json.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import torch

from panohair.config import InvertConfig
from panohair.errors import require
from panohair.generate import generate_latent
from panohair.geometry.cameras import orbit_poses
from panohair.geometry.projection import angle_to_rgb, with_legend
from panohair.invert.inputs import camera_yaw_degrees, load_camera, load_photo
from panohair.invert.pti import InversionSettings, invert
from panohair.io.atomic import ensure_dir, write_text
from panohair.io.checkpoints import save_checkpoint
from panohair.io.images import contact_sheet, save_png
from panohair.io.plots import line_plot
from panohair.progress import progress_bar
from panohair.strands.pipeline import check_strand_options

__all__ = ["NOVEL_YAWS", "novel_view_cameras", "run", "write_loss_curves", "write_novel_views"]

NOVEL_YAWS = (0.0, 90.0, 180.0, 270.0)
"""Yaw (degrees) of the novel views written, measured like :func:`camera_yaw_degrees`."""


def novel_view_cameras(pitch: float = 0.0) -> torch.Tensor:
    """(4, 25) cameras at :data:`NOVEL_YAWS`, level."""
    return orbit_poses(len(NOVEL_YAWS), pitch=pitch)


def write_loss_curves(path: Path, history: dict[str, list[float]]) -> Path:
    """The stages' losses against the step (stage 2's steps continue stage 1's count)."""
    n1 = len(history.get("latent/total", []))
    series = {}
    for key, values in history.items():
        if values:
            start = 1 if key.startswith("latent/") else n1 + 1
            series[key] = (list(range(start, start + len(values))), values)
    return line_plot(path, series, title="inversion losses (stage 1: latent, stage 2: generator)")


def write_novel_views(teacher, z: torch.Tensor, out: Path, resolution: int) -> list[str]:
    """novel_views.png, and where the teacher gives hair masks (the synthetic one; PanoHead with
    a segmenter) hair_mask.png and orientation.png, at :data:`NOVEL_YAWS`. Returns notes."""
    from panohair.errors import InputError
    from panohair.generate import teacher_image
    from panohair.supervision.gabor import CONFIDENCE_THRESHOLD, orientation_map

    cams = novel_view_cameras()
    try:
        with torch.no_grad():
            r = teacher.render(z.expand(len(cams), -1), cams, resolution, gabor=False)
    except InputError as exc:  # PanoHead without a segmenter: the student's previews still have both
        save_png(out / "novel_views.png", contact_sheet(list(teacher_image(teacher, z, cams, resolution)), len(cams)))
        return [f"hair_mask.png and orientation.png not written ({exc}); see previews/"]
    save_png(out / "novel_views.png", contact_sheet(list(r.image), len(cams)))
    gabor = orientation_map(r.image)
    weight = r.hair_mask[:, 0] * (gabor.confidence > CONFIDENCE_THRESHOLD)
    save_png(out / "hair_mask.png", contact_sheet([m.expand(3, -1, -1) for m in r.hair_mask], len(cams)))
    save_png(out / "orientation.png", contact_sheet(
        [with_legend(angle_to_rgb(gabor.theta[i], weight[i])) for i in range(len(cams))], len(cams)))
    return []


def _check(cfg: InvertConfig) -> None:
    require(cfg.image is not None, "--image PHOTO is required")
    require(cfg.latent_steps >= 0 and cfg.tune_steps >= 0, "--latent-steps and --tune-steps must be >= 0")
    require(1 <= cfg.starts <= 1024, f"--starts {cfg.starts} is out of range [1, 1024]")
    require(32 <= cfg.invert_resolution <= 512, f"--invert-resolution {cfg.invert_resolution} is out of range [32, 512]")
    require(64 <= cfg.preview_resolution <= 1024, f"--preview-resolution {cfg.preview_resolution} is out of range [64, 1024]")
    check_strand_options(cfg)


def run(cfg: InvertConfig) -> None:
    """``panohair invert``."""
    from panohair.extract.pipeline import setup_extraction

    _check(cfg)
    # Every input is read and checked before any work (and before the output folder exists).
    photo, photo_info = load_photo(Path(cfg.image), cfg.invert_resolution)
    camera, camera_text = load_camera(cfg.camera, Path(cfg.image).name)
    lpips = None
    if cfg.lpips is not None:
        from panohair.invert.lpips import load_lpips

        lpips = load_lpips(cfg.lpips)
    setup = setup_extraction(cfg)
    teacher = setup.teacher
    out = ensure_dir(cfg.out)
    print(f"camera: {camera_text}, yaw {camera_yaw_degrees(camera):.1f} deg")
    settings = InversionSettings.from_config(cfg)
    t_all = time.perf_counter()
    with progress_bar() as bar:
        task = bar.add_task("inversion", total=settings.latent_steps + settings.tune_steps, status="random starts")

        def progress(stage: str, step: int, total: int, loss: float) -> None:
            bar.update(task, advance=1, status=f"{stage} {step}/{total} loss {loss:.4f}")

        t = time.perf_counter()
        result = invert(teacher, photo, camera, settings, progress=progress, lpips=lpips)
        t_invert = time.perf_counter() - t

        save_png(out / "input.png", photo[0])
        save_png(out / "reconstruction.png", contact_sheet(
            [torch.nn.functional.interpolate(photo, size=result.reconstruction.shape[-2:], mode="area")[0],
             result.reconstruction[0]], 2))
        meta = {"kind": "panohair-latent", "teacher": teacher.name, "camera": camera[0].tolist(),
                "camera_source": camera_text, "image": str(cfg.image), "photo": photo_info}
        save_checkpoint(out / "latent", result.latent, meta)
        save_checkpoint(out / "generator_tuned", result.tuned,
                        {"kind": "panohair-tuned-generator", "teacher": teacher.name,
                         "stage2_steps": settings.tune_steps, "note": "load with the latent of latent.safetensors"})
        write_loss_curves(out / "loss_curves.png", result.history)

        bar.update(task, status="novel views")
        notes = write_novel_views(teacher, result.z, out, cfg.preview_resolution)
    # The pipeline runs on the tuned teacher, which invert() left in place.
    with progress_bar() as bar:
        task = bar.add_task("hairstyle", total=4, status="head and hair volume")
        body = generate_latent(setup, result.z, out, cfg.strands, cfg.points, cfg.seed, cfg.preview_resolution,
                               bar=(bar, task))
    total = time.perf_counter() - t_all
    final = {k: v[-1] for k, v in result.history.items() if v}
    for note in notes:
        print(note)
    report = {"image": str(cfg.image), "notes": notes, "photo": photo_info, "camera": camera_text,
              "camera_yaw_degrees": round(camera_yaw_degrees(camera), 3),
              "settings": {k: str(v) for k, v in asdict(cfg).items()},
              "inversion": {"seconds": round(t_invert, 3), "search_loss": result.search_loss,
                            "final_losses": final,
                            "reconstruction_psnr": _psnr(result.reconstruction, photo)},
              **body, "total_seconds": round(total + setup.seconds, 3)}
    write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    print(json.dumps({"out": str(out), "inversion_seconds": report["inversion"]["seconds"],
                      "total_seconds": report["total_seconds"]}))


def _psnr(render: torch.Tensor, photo: torch.Tensor) -> float:
    target = torch.nn.functional.interpolate(photo, size=render.shape[-2:], mode="area")
    mse = float(((render - target) ** 2).mean())
    return round(10 * math.log10(1.0 / max(mse, 1e-12)), 3)
