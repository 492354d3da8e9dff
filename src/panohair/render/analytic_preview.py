"""An analytic head through the whole rendering core: the foundation's end-to-end check.

The scene is an ellipsoid "head" whose upper part is "hair" with a stripe texture that runs along
the meridians of a vertical axis. Its 3D orientation field is known exactly (o = ∇A × ∇s with A the
azimuth, so o is tangent to the surface and A is constant along o), which lets us check the chain
cameras → volume rendering (paper Eqs. 1 and 3) → first-sign-change surface → Plücker projection
→ Gabor orientation map end to end: the Gabor angles of the rendered image must agree with the
projected true orientations.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict

import torch
from torch import Tensor

from panohair.config import AnalyticPreviewConfig
from panohair.devices import resolve_device
from panohair.errors import require
from panohair.eval.metrics import gabor_fidelity
from panohair.geometry.cameras import sample_overlapping_views, view_overlap
from panohair.geometry.projection import (
    angle_to_rgb,
    orientation_legend,
    project_orientations,
    with_legend,
)
from panohair.io.atomic import ensure_dir, write_text
from panohair.io.images import contact_sheet, save_png
from panohair.progress import track
from panohair.render.rays import camera_rays
from panohair.render.sdf2dens import SDF2Dens
from panohair.render.surface import find_surface
from panohair.render.volume import render_rays
from panohair.supervision.gabor import CONFIDENCE_THRESHOLD, orientation_map
from panohair.teachers.synthetic.fields import ellipsoid_sdf as _ellipsoid

AXES = (0.19, 0.25, 0.22)
HAIRLINE_Y = 0.02
BETA = 3e-4


def ellipsoid_sdf(x: Tensor, axes=AXES) -> Tensor:
    """Signed distance (N, M) to the origin-centred head ellipsoid at x (N, M, 3), negative inside
    (the synthetic teacher's k0(k0 − 1)/k1 primitive: exact on the surface, |∇s| = 1 there)."""
    return _ellipsoid(*x.unbind(-1), *axes)


def azimuth(x: Tensor) -> Tensor:
    """Angle (N, M) of x around the vertical axis: constant along the meridians."""
    return torch.atan2(x[..., 0], x[..., 2])


def true_orientation(x: Tensor) -> Tensor:
    """Unit meridian direction (N, M, 3), pointing down: ∇A × ∇s, tangent to the ellipsoid."""
    with torch.enable_grad():
        p = x.detach().requires_grad_(True)
        ga = torch.autograd.grad(azimuth(p).sum(), p)[0]
        gs = torch.autograd.grad(ellipsoid_sdf(p).sum(), p)[0]
    o = torch.nn.functional.normalize(torch.linalg.cross(ga, gs), dim=-1)
    return torch.where(o[..., 1:2] > 0, -o, o)


def albedo(x: Tensor, stripes: int) -> Tensor:
    """Colour (N, M, 3): skin below the hairline, striped brown hair above, stripes fading at the
    crown where they converge."""
    hair = (x[..., 1] > HAIRLINE_Y).to(x.dtype).unsqueeze(-1)
    rho = x[..., [0, 2]].norm(dim=-1)
    fade = (rho / 0.08).clamp(0, 1).unsqueeze(-1)
    stripe = 0.5 + 0.5 * torch.cos(stripes * azimuth(x)).unsqueeze(-1)
    hair_rgb = torch.tensor([0.45, 0.30, 0.18], dtype=x.dtype, device=x.device) * (0.55 + 0.45 * (fade * stripe + (1 - fade) * 0.5))
    skin = torch.tensor([0.85, 0.68, 0.58], dtype=x.dtype, device=x.device).expand_as(hair_rgb)
    return hair * hair_rgb + (1 - hair) * skin


def render_view(c: Tensor, resolution: int, stripes: int, device) -> dict[str, Tensor]:
    """Render one camera (1, 25): image (3, S, S), depth, hit mask, hair mask, true θ and weight."""
    activation = SDF2Dens(beta_init=BETA, learnable=False).to(device)
    origins, dirs = camera_rays(c.to(device), resolution)

    def field(p: Tensor):
        return ellipsoid_sdf(p), albedo(p, stripes)

    out = render_rays(field, origins, dirs, n_coarse=64, n_fine=64, activation=activation,
                      chunk=16384)
    hit = find_surface(lambda p: ellipsoid_sdf(p), origins, dirs, out.t_samples, out.raw, refine_steps=4)
    n = torch.nn.functional.normalize(hit.points / torch.tensor(AXES, device=device) ** 2, dim=-1)
    shade = 0.35 + 0.65 * (-(n * dirs).sum(-1)).clamp_min(0)
    rgb = out.values * shade.unsqueeze(-1) + (1 - out.opacity).unsqueeze(-1)  # white background
    theta, weight = project_orientations(hit.points, true_orientation(hit.points), c.to(device))
    hair = hit.hit & (hit.points[..., 1] > HAIRLINE_Y)
    s = resolution
    return {
        "image": rgb[0].T.reshape(3, s, s).clamp(0, 1),
        "depth": out.depth[0].reshape(s, s),
        "hit": hit.hit[0].reshape(s, s),
        "hair": hair[0].reshape(s, s),
        "theta": theta[0].reshape(s, s),
        "weight": weight[0].reshape(s, s),
    }


def run(cfg: AnalyticPreviewConfig) -> dict:
    """Render ``cfg.views`` overlapping views, run Gabor, write PNGs and ``report.json``."""
    require(32 <= cfg.resolution <= 1024, f"resolution {cfg.resolution} is out of range [32, 1024]")
    require(1 <= cfg.views <= 16, f"views {cfg.views} is out of range [1, 16]")
    device = resolve_device(cfg.device)
    out = ensure_dir(cfg.out)
    t0 = time.perf_counter()
    cams = sample_overlapping_views(cfg.views, torch.Generator().manual_seed(cfg.seed))
    stripes = max(8, round(0.5 * cfg.resolution))  # ≈ 4.3 px wavelength, the Gabor filter's
    tiles, per_view = [], []
    for i in track(range(cfg.views), "rendering views"):
        v = render_view(cams[i: i + 1], cfg.resolution, stripes, device)
        gabor = orientation_map(v["image"][None])
        conf = gabor.confidence[0]
        err, sel = gabor_fidelity(gabor.theta, gabor.confidence, v["theta"][None], v["weight"][None],
                                  v["hair"][None].float())
        sel = sel[0]
        per_view.append({
            "overlap_with_first": float(view_overlap(cams[:1], cams[i: i + 1])[0]),
            "hair_pixels": int(v["hair"].sum()),
            "confident_share": float(sel.sum() / v["hair"].sum().clamp_min(1)),
            "gabor_vs_true_median_deg": float(err.median()) if err.numel() else None,
            "gabor_vs_true_mean_deg": float(err.mean()) if err.numel() else None,
        })
        depth = v["depth"]
        hit = v["hit"]
        dnorm = torch.where(hit, (depth - depth[hit].min()) / (depth[hit].max() - depth[hit].min() + 1e-9), torch.ones_like(depth))
        true_rgb = with_legend(angle_to_rgb(v["theta"]) * v["hair"][..., None])
        gabor_rgb = with_legend(angle_to_rgb(gabor.theta[0], conf) * v["hair"][..., None])
        images = {
            "image": v["image"], "depth": 1 - dnorm, "hair_mask": v["hair"].float(),
            "orientation_true": true_rgb, "orientation_gabor": gabor_rgb, "gabor_confidence": conf,
        }
        for name, im in images.items():
            save_png(out / f"view{i}_{name}.png", im)
        tiles += list(images.values())
    save_png(out / "orientation_legend.png", orientation_legend(128))
    save_png(out / "contact_sheet.png", contact_sheet(tiles, columns=6))
    report = {
        "command": "preview-analytic",
        "config": {k: str(v) for k, v in asdict(cfg).items()},
        "seconds": round(time.perf_counter() - t0, 3),
        "confidence_threshold": CONFIDENCE_THRESHOLD,
        "views": per_view,
    }
    write_text(out / "report.json", json.dumps(report, indent=2))
    print(f"wrote {len(tiles) + 2} PNGs and report.json to {out} in {report['seconds']:.1f} s")
    for i, v in enumerate(per_view):
        print(f"  view {i}: overlap {v['overlap_with_first']:.2f}, Gabor vs true orientation median "
              f"{v['gabor_vs_true_median_deg']:.1f}° on {100 * v['confident_share']:.0f} % of hair pixels")
    return report
