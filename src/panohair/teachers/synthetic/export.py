"""``panohair teacher render``: the synthetic teacher's images, masks, orientation maps and truth."""

from __future__ import annotations

import json
import time
from dataclasses import asdict

from panohair.config import TeacherRenderConfig
from panohair.devices import resolve_device
from panohair.errors import require
from panohair.eval.metrics import gabor_fidelity
from panohair.geometry.cameras import orbit_poses
from panohair.geometry.projection import angle_to_rgb, orientation_legend, with_legend
from panohair.io.atomic import ensure_dir, write_text
from panohair.io.images import contact_sheet, save_png
from panohair.progress import track
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD
from panohair.teachers.synthetic.params import family_of, latent_from_seed
from panohair.teachers.synthetic.teacher import SyntheticTeacher
from panohair.teachers.synthetic.truth import export_truth


def run(cfg: TeacherRenderConfig) -> dict:
    require(64 <= cfg.resolution <= 1024, f"resolution {cfg.resolution} is out of range [64, 1024]")
    require(1 <= cfg.views <= 64, f"views {cfg.views} is out of range [1, 64]")
    require(64 <= cfg.truth_resolution <= 512, f"truth resolution {cfg.truth_resolution} is out of range [64, 512]")
    require(cfg.seed >= 0, f"seed {cfg.seed} must be non-negative")
    device = resolve_device(cfg.device)
    out = ensure_dir(cfg.out)
    t0 = time.perf_counter()
    teacher = SyntheticTeacher(device=device)
    z = latent_from_seed(cfg.seed).to(device)
    heads = teacher.heads(z)
    cams = orbit_poses(cfg.views, pitch=cfg.pitch)
    tiles, views = [], []
    for i in track(range(cfg.views), "rendering teacher views"):
        r = teacher.render(z, cams[i: i + 1], cfg.resolution)
        hair = r.hair_mask[0, 0] > 0.5
        conf = r.gabor.confidence[0]
        err, sel = gabor_fidelity(r.gabor.theta, r.gabor.confidence, r.extras["theta_true"],
                                  r.extras["theta_weight"], r.hair_mask[:, 0])
        views.append({
            "camera": cams[i].tolist(),
            "hair_pixels": int(hair.sum()),
            "confident_share": float(sel.sum() / hair.sum().clamp_min(1)),
            "gabor_vs_true_median_deg": float(err.median()) if err.numel() else None,
            "gabor_vs_true_mean_deg": float(err.mean()) if err.numel() else None,
        })
        maps = {
            "image": r.image[0],
            "hair_mask": r.hair_mask[0, 0],
            "face_mask": r.face_mask[0, 0],
            "orientation_true": with_legend(angle_to_rgb(r.extras["theta_true"][0]) * hair[..., None]),
            "orientation_gabor": with_legend(angle_to_rgb(r.gabor.theta[0], conf) * hair[..., None]),
            "gabor_confidence": conf,
        }
        for name, im in maps.items():
            save_png(out / f"view{i}_{name}.png", im.detach())
        tiles += [m.detach() for m in maps.values()]
    save_png(out / "orientation_legend.png", orientation_legend(128))
    save_png(out / "contact_sheet.png", contact_sheet(tiles, columns=6))
    t_render = time.perf_counter() - t0
    counts = export_truth(heads.detach(), z, out / "truth", cfg.truth_resolution)
    report = {
        "command": "teacher render",
        "config": {k: str(v) for k, v in asdict(cfg).items()},
        "family": family_of(heads.params)[0],
        "confidence_threshold": CONFIDENCE_THRESHOLD,
        "seconds": {"render": round(t_render, 3), "truth": round(time.perf_counter() - t0 - t_render, 3)},
        "truth": counts,
        "views": views,
    }
    write_text(out / "report.json", json.dumps(report, indent=2))
    print(f"seed {cfg.seed} ({report['family']}): wrote {len(tiles) + 2} PNGs, report.json and truth/ to {out}")
    return report
