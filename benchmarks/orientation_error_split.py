"""Where the student's Angle3D error lies: in the image plane or in depth, and what the Gabor
targets there are worth.

    .venv/bin/python benchmarks/orientation_error_split.py [--checkpoint C] [--seeds 1002,1006,1000,1004]
        [--resolution 128] [--gabor-resolution 256]

Part 1, at the student's own surface hair points of each seed's standard views (as ``panohair
eval`` reads Angle3D): the 3D angle to the synthetic teacher's true orientation; the angle between
the two lines as each view's image shows them (geometry/projection.project_orientations: the part
a 2D orientation map can supervise); and |cos| of each line with the ray (how far it points into the view). If the 3D error were
depth ambiguity, the in-image angle would be small.

Part 2, on the teacher's own renders at ``--gabor-resolution``: the Gabor map's angle to the true
2D orientation on hair pixels, by confidence band (supervision/gabor.py; training keeps > 0.6), and
the share of hair pixels above 0.6. Together they say whether the 2D targets could supervise the
points the student gets wrong.
"""

from __future__ import annotations

import argparse

import torch
import torch.nn.functional as F

from panohair.eval.evaluate import load_student, parse_seeds, student_views
from panohair.eval.metrics import angle3d_per_point_deg, gabor_fidelity
from panohair.geometry.cameras import standard_views
from panohair.geometry.projection import orientation_error, project_orientations
from panohair.render.rays import camera_rays
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD
from panohair.teachers.registry import make_teacher
from panohair.teachers.synthetic.params import latent_from_seed

BANDS = ((0.6, 1.01), (0.5, 0.6), (0.4, 0.5), (0.3, 0.4), (0.0, 0.3))


def split_seed(model, teacher, seed: int, resolution: int) -> dict[str, float]:
    """Part 1 for one seed: mean 3D and in-image angles (degrees), mean |cos(line, ray)|."""
    cams, z = standard_views(seed, 5), latent_from_seed(seed)
    with torch.enable_grad():  # student_views takes the SDF's gradient (the normals)
        sv = student_views(model, teacher.trigrid(z), cams, resolution)
    true = teacher.heads(z).orientation(sv["points"].reshape(1, -1, 3)).reshape(sv["points"].shape)
    sel = sv["hit"] & (sv["hair_prob"] > 0.5)  # (V, S²)
    a3, _ = angle3d_per_point_deg(sv["orientation"][sel], true[sel])
    # The lines as each view's image shows them (what a 2D orientation map could supervise).
    theta_s, _ = project_orientations(sv["points"], sv["orientation"], cams)
    theta_t, _ = project_orientations(sv["points"], true, cams)
    a2 = torch.rad2deg(orientation_error(theta_s[sel], theta_t[sel]))
    _, rays = camera_rays(cams, resolution)
    d = F.normalize(rays[sel], dim=-1)
    return {"angle3d": float(a3.mean()), "in_image": float(a2.mean()),
            "cos_ray_truth": float((F.normalize(true[sel], dim=-1) * d).sum(-1).abs().mean()),
            "cos_ray_student": float((F.normalize(sv["orientation"][sel], dim=-1) * d).sum(-1).abs().mean())}


def gabor_bands(teacher, seed: int, resolution: int) -> tuple[float, list[tuple[float, float, int, float]]]:
    """Part 2 for one seed: share of hair pixels above the threshold, and per band (lo, hi,
    pixels, median error in degrees)."""
    cams, z = standard_views(seed, 5), latent_from_seed(seed)
    r = teacher.render(z.repeat(5, 1), cams, resolution, gabor=True)
    hair = r.hair_mask[:, 0]
    share = float(((hair > 0.5) & (r.gabor.confidence > CONFIDENCE_THRESHOLD)).sum() / (hair > 0.5).sum())
    err, sel = gabor_fidelity(r.gabor.theta, r.gabor.confidence, r.extras["theta_true"],
                              r.extras["theta_weight"], hair, threshold=0.0)
    conf = r.gabor.confidence[sel]
    rows = []
    for lo, hi in BANDS:
        e = err[(conf > lo) & (conf <= hi)]
        rows.append((lo, min(hi, 1.0), int(e.numel()), float(e.median()) if e.numel() else float("nan")))
    return share, rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--seeds", default="1002,1006,1000,1004")
    ap.add_argument("--resolution", type=int, default=128)
    ap.add_argument("--gabor-resolution", type=int, default=256)
    args = ap.parse_args()
    torch.set_grad_enabled(False)
    model, _ = load_student(args.checkpoint, "cpu")
    teacher = make_teacher("synthetic")
    for seed in parse_seeds(args.seeds):
        s = split_seed(model, teacher, seed, args.resolution)
        share, bands = gabor_bands(teacher, seed, args.gabor_resolution)
        print(f"seed {seed}: Angle3D {s['angle3d']:.1f}°, in the image {s['in_image']:.1f}°; "
              f"|cos(line, ray)| truth {s['cos_ray_truth']:.2f}, student {s['cos_ray_student']:.2f}; "
              f"confident Gabor hair pixels {share * 100:.0f} %")
        print("  Gabor vs true 2D, median by confidence: " + ", ".join(
            f"{lo:.1f}–{hi:.1f} {med:.1f}° ({n})" for lo, hi, n, med in bands))


if __name__ == "__main__":
    main()
