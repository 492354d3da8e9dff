"""The teacher's image orientations lifted onto the hair surface (test time; ours, not the paper's).

The student's orientation head is fitted to Gabor maps of the teacher's images over many latents,
and on curls it falls well short of them (seed 1008: 21.7° from the truth at the hair-surface
vertices some view sees with a confident Gabor angle, where those angles are 2–6° off in 2D). At
generation time the teacher is at hand, so its images can be read for this one latent directly.

A vertex p seen in view j with Gabor angle θ_j constrains its 3D orientation o to the plane through
the camera ray and the image direction (sin θ_j, cos θ_j): o · m_j = 0, with
m_j = r̂_j × w_j, r̂_j the unit ray to p and w_j the world vector in p's depth plane that projects
along that image direction. Hair lies in its surface (o · n = 0), and the student's own
orientation o_s is kept as a weak prior, so o is the eigenvector of the least eigenvalue of

    A = Σ_j w_j m_j m_jᵀ + λ W n nᵀ − μ W o_s o_sᵀ,    W = max(Σ_j w_j, w_min),

with w_j = c_j · cos²γ_j (c_j the Gabor confidence, γ_j the angle between the ray and the normal:
at grazing views a small 2D error is a large 3D one). A view counts where the vertex is the
teacher's first surface along the ray (its depth map, within ``depth_tolerance``), the teacher's
hair mask is set, c_j is above :data:`LIFT_THRESHOLD` and the view is not grazing
(:data:`MIN_VIEW_COSINE`). Vertices that no view
sees that way keep the student's orientation.

Measured (stop 48, docs/measured_figures.md): with 9 views on seeds 1000–1009 at 512³ the hair-surface vertices come
from 18.6° to 16.2° of the truth (seen 61 %: 14.1° → 10.6°) and the strands from 24.1° to 22.5°,
but fewer strand lengths fall within 20 % of the true ones (60 % against 64 %), and on held-out
seeds 2000–2004 both strand figures are worse; so it is opt-in (``--lift-views``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.geometry.cameras import camera_centers, camera_vector, split_camera_vector, yaw_pitch_pose
from panohair.geometry.projection import project_points, sample_image

__all__ = ["LIFT_RESOLUTION", "lift_cameras", "lift_from_teacher", "lift_orientations", "view_plane_normals"]

LIFT_RESOLUTION = 512
"""Render size of the lift's views: the Gabor filter's frequency is tuned to the teacher's stripes
at PanoHead's 512²."""

TANGENT_WEIGHT = 1.0
"""λ: the pull into the tangent plane, relative to the views' total weight."""

PRIOR_WEIGHT = 0.2
"""μ: the student's orientation as a prior, relative to the views' total weight (it decides
where the views leave the direction open, and tempers one weak view)."""

MIN_VIEW_COSINE = 0.25
"""The least cos γ (ray against normal) at which a view counts: at grazing views the view plane
turns into the tangent plane and fixes no direction in it (γ > 75.5°)."""

LIFT_THRESHOLD = 0.3
"""The Gabor confidence a view needs at a vertex to count: below the supervision's 0.6, since the
lift weighs each view by its confidence anyway (at 0.6 on seed 1008 only 39 % of the hair
vertices were seen by one of 9 views, at 0.3 54 %)."""


def lift_cameras(views: int) -> Tensor:
    """(views, 25) cameras around the head: two thirds (rounded up) in a ring a little above the
    face's height, the rest in a ring higher up (the crown), turned half a step of the lower ring."""
    if views < 1:
        raise ValueError(f"need at least one view, got {views}")
    low = math.ceil(2 * views / 3)
    high = views - low
    # the upper ring starts half a step of the lower one round, so no two views share a yaw
    yaw = [2 * math.pi * i / low for i in range(low)] + [2 * math.pi * i / high + math.pi / low for i in range(high)]
    pitch = [-0.15] * low + [-0.7] * high
    return camera_vector(yaw_pitch_pose(torch.tensor(yaw), torch.tensor(pitch)))


def view_plane_normals(points: Tensor, camera: Tensor, theta: Tensor) -> Tensor:
    """Unit normals m (M, 3) of the planes a 3D line through each point (M, 3) must lie in to
    project along the image angle θ (M,) (DESIGN.md's convention: direction (sin θ, cos θ), x the
    column, y the row) in the camera (1, 25)."""
    c2w, K = split_camera_vector(camera.to(points))
    R = c2w[0, :3, :3]
    ray = F.normalize(points - camera_centers(camera.to(points))[0], dim=-1)
    # a displacement at constant camera depth projects along (fx·dx, fy·dy)
    w_cam = torch.stack([torch.sin(theta) / K[0, 0, 0], torch.cos(theta) / K[0, 1, 1], torch.zeros_like(theta)], -1)
    return F.normalize(torch.linalg.cross(ray, w_cam @ R.T, dim=-1), dim=-1, eps=1e-12)


def lift_orientations(points: Tensor, normals: Tensor, orientation: Tensor, cameras: Tensor, theta: Tensor,
                      confidence: Tensor, hair_mask: Tensor, depth: Tensor, depth_tolerance: float = 0.004,
                      tangent_weight: float = TANGENT_WEIGHT, prior_weight: float = PRIOR_WEIGHT,
                      threshold: float = LIFT_THRESHOLD) -> tuple[Tensor, Tensor]:
    """Orientations (M, 3) of surface points (M, 3) with normals (M, 3) and the student's
    orientations (M, 3), lifted from V views (module docstring): cameras (V, 25), Gabor angle and
    confidence (V, S, S), the teacher's hair mask (V, 1, S, S) and ray-distance depth (V, 1, S, S).
    Returns the orientations (unit; the student's where no view sees the point) and the views'
    total weight per point (M,) (0: unseen)."""
    m_pts = points.shape[0]
    for name, t in (("normals", normals), ("orientation", orientation)):
        if t.shape != points.shape:
            raise ValueError(f"{name} must have shape {tuple(points.shape)}, got {tuple(t.shape)}")
    n = F.normalize(normals.to(points), dim=-1, eps=1e-12)
    o_s = F.normalize(orientation.to(points), dim=-1, eps=1e-12)
    s = theta.shape[-1]
    A = points.new_zeros(m_pts, 3, 3)
    total = points.new_zeros(m_pts)
    for j in range(cameras.shape[0]):
        cam = cameras[j: j + 1].to(points)
        uv, zc = project_points(points[None], cam, s)

        def read(img: Tensor) -> Tensor:
            return sample_image(img.reshape(1, 1, s, s).to(points), uv)[0, :, 0]

        th, conf, hair, dep = read(theta[j]), read(confidence[j]), read(hair_mask[j]), read(depth[j])
        ray = points - camera_centers(cam)[0]
        dist = ray.norm(dim=-1)
        cos_view = (-(ray * n).sum(-1) / dist.clamp_min(1e-12)).clamp_min(0.0)
        seen = ((zc[0] > 0) & ((dist - dep).abs() < depth_tolerance) & (hair > 0.5) & (conf > threshold)
                & (cos_view > MIN_VIEW_COSINE))
        w = torch.where(seen, conf * cos_view ** 2, torch.zeros_like(conf))
        m = view_plane_normals(points, cam, th)
        A += w[:, None, None] * m[:, :, None] * m[:, None, :]
        total += w
    scale = total.clamp_min(0.05)[:, None, None]
    A = A + scale * (tangent_weight * n[:, :, None] * n[:, None, :] - prior_weight * o_s[:, :, None] * o_s[:, None, :])
    _, vectors = torch.linalg.eigh(A.double())
    lifted = vectors[:, :, 0].to(points)
    lifted = lifted * torch.where((lifted * o_s).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    return torch.where((total > 0)[:, None], lifted, o_s), total


@torch.no_grad()
def lift_from_teacher(teacher, z: Tensor, points: Tensor, normals: Tensor, orientation: Tensor, views: int,
                      resolution: int = LIFT_RESOLUTION, batch: int = 4, depth_tolerance: float = 0.004
                      ) -> tuple[Tensor, Tensor]:
    """:func:`lift_orientations` from ``views`` renders of ``teacher`` for latent z (1, Z) at
    :func:`lift_cameras`, ``batch`` views at a time (the teacher's depth map is its
    ``extras["depth"]``)."""
    cams = lift_cameras(views)
    parts = []
    for c in cams.split(batch):
        r = teacher.render(z.expand(c.shape[0], -1), c.to(z.device), resolution=resolution, gabor=True)
        if "depth" not in r.extras:
            raise ValueError(f"teacher {getattr(teacher, 'name', teacher)!r} gives no depth map: the lift needs one")
        used = r.extras.get("cameras", c)  # PanoHead's camera offset renders from shifted cameras
        parts.append((used.cpu(), r.gabor.theta.cpu(), r.gabor.confidence.cpu(), r.hair_mask.cpu(),
                      r.extras["depth"].cpu()))
    cams, theta, conf, hair, depth = (torch.cat(p) for p in zip(*parts))
    return lift_orientations(points, normals, orientation, cams, theta, conf, hair, depth,
                             depth_tolerance=depth_tolerance)
