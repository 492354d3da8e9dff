"""PanoHead camera conventions, batched.

World frame: y up, the face looks toward +z, the head sits near the origin inside [-0.5, 0.5]^3.
Camera frame: OpenCV (x right, y down, z forward). A camera is PanoHead's 25-float vector: the 16
entries of the 4x4 cam2world matrix row-major, then the 9 entries of the normalised intrinsics K
(focal in units of image width, principal point 0.5). The frontal camera sits at (0, 0, 2.7) with
cam2world rotation diag(1, -1, -1).

Angles follow PanoHead's look-at sampler: ``h`` is the horizontal angle (π/2 = frontal) and ``v``
the polar parameter (π/2 = the equator), remapped by φ = arccos(1 - 2v/π). ``yaw``/``pitch`` are
offsets from frontal, h = π/2 + yaw, v = π/2 + pitch: yaw > 0 moves the camera toward +x, pitch < 0
puts it above the head (PanoHead's scripts use pitch -0.2 rad for a slightly raised view).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

RADIUS = 2.7
"""Camera distance from the origin used everywhere in PanoHead."""
FOCAL = 4.2647
"""Focal length in units of the image width (horizontal FOV 13.37°)."""
PRINCIPAL = 0.5


def intrinsics(
    focal: float = FOCAL, batch: int | None = None, dtype=torch.float32, device=None
) -> Tensor:
    """Normalised intrinsics K: (3, 3), or (batch, 3, 3) when ``batch`` is given."""
    K = torch.tensor(
        [[focal, 0.0, PRINCIPAL], [0.0, focal, PRINCIPAL], [0.0, 0.0, 1.0]],
        dtype=dtype,
        device=device,
    )
    return K if batch is None else K.expand(batch, 3, 3).clone()


def look_at(origin: Tensor, target: Tensor | None = None) -> Tensor:
    """cam2world matrices for cameras at ``origin`` looking at ``target``, world y up.

    origin: (N, 3); target: (N, 3) or (3,) (default: the world origin). Returns (N, 4, 4).
    Columns of the rotation are (right, down-in-image, forward) in world coordinates: OpenCV axes.
    The camera must not look straight along ±y (the up vector would be parallel to forward).
    """
    if target is None:
        target = torch.zeros(3, dtype=origin.dtype, device=origin.device)
    forward = torch.nn.functional.normalize(target.expand_as(origin) - origin, dim=-1)
    up = torch.tensor([0.0, 1.0, 0.0], dtype=origin.dtype, device=origin.device).expand_as(forward)
    right = -torch.nn.functional.normalize(torch.linalg.cross(up, forward), dim=-1)
    down = torch.nn.functional.normalize(torch.linalg.cross(forward, right), dim=-1)
    m = torch.eye(4, dtype=origin.dtype, device=origin.device).repeat(origin.shape[0], 1, 1)
    m[:, :3, 0] = right
    m[:, :3, 1] = down
    m[:, :3, 2] = forward
    m[:, :3, 3] = origin
    return m


def lookat_pose(
    h: Tensor | float,
    v: Tensor | float,
    radius: float = RADIUS,
    lookat: Tensor | None = None,
) -> Tensor:
    """PanoHead's look-at pose sampler (deterministic part), batched.

    h, v: (N,) or scalars, radians. φ = arccos(1 - 2v/π); the origin is
    r·(sin φ cos(π - h), cos φ, sin φ sin(π - h)), i.e. on the sphere around the world origin
    (not around ``lookat``). Returns cam2world (N, 4, 4).
    """
    h = torch.as_tensor(h, dtype=torch.float32).reshape(-1)
    v = torch.as_tensor(v, dtype=h.dtype).reshape(-1)
    h, v = torch.broadcast_tensors(h, v)
    v = v.clamp(1e-5, math.pi - 1e-5)
    phi = torch.arccos(1 - 2 * v / math.pi)
    origin = radius * torch.stack(
        [torch.sin(phi) * torch.cos(math.pi - h), torch.cos(phi), torch.sin(phi) * torch.sin(math.pi - h)],
        dim=-1,
    )
    if lookat is not None:
        lookat = lookat.to(origin)
    return look_at(origin, lookat)


def yaw_pitch_pose(yaw: Tensor | float, pitch: Tensor | float, radius: float = RADIUS) -> Tensor:
    """cam2world (N, 4, 4) for offsets from frontal: h = π/2 + yaw, v = π/2 + pitch."""
    return lookat_pose(torch.as_tensor(yaw, dtype=torch.float32) + math.pi / 2,
                       torch.as_tensor(pitch, dtype=torch.float32) + math.pi / 2, radius)


def camera_vector(cam2world: Tensor, K: Tensor | None = None) -> Tensor:
    """Pack cam2world (N, 4, 4) and K ((3, 3) or (N, 3, 3); default PanoHead's) into (N, 25)."""
    n = cam2world.shape[0]
    if K is None:
        K = intrinsics(dtype=cam2world.dtype, device=cam2world.device)
    K = K.to(cam2world).expand(n, 3, 3)
    return torch.cat([cam2world.reshape(n, 16), K.reshape(n, 9)], dim=-1)


def split_camera_vector(c: Tensor) -> tuple[Tensor, Tensor]:
    """Unpack (N, 25) camera vectors into cam2world (N, 4, 4) and K (N, 3, 3)."""
    if c.ndim != 2 or c.shape[-1] != 25:
        raise ValueError(f"camera vectors must have shape (N, 25), got {tuple(c.shape)}")
    return c[:, :16].reshape(-1, 4, 4), c[:, 16:].reshape(-1, 3, 3)


def frontal_camera(batch: int = 1, device=None) -> Tensor:
    """The frontal camera vector(s) (batch, 25): origin (0, 0, 2.7), looking at the origin."""
    return camera_vector(yaw_pitch_pose(torch.zeros(batch), torch.zeros(batch))).to(device)


def world_to_camera(cam2world: Tensor) -> tuple[Tensor, Tensor]:
    """Rotation R (N, 3, 3) and translation t (N, 3) with x_cam = R x_world + t."""
    R = cam2world[:, :3, :3].transpose(1, 2)
    t = -(R @ cam2world[:, :3, 3:4]).squeeze(-1)
    return R, t


def camera_centers(c: Tensor) -> Tensor:
    """Camera centres (N, 3) in world coordinates from camera vectors (N, 25)."""
    return split_camera_vector(c)[0][:, :3, 3]


# --------------------------------------------------------------------------------------------
# Pose distributions and overlapping views
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseRange:
    """Yaw/pitch offsets from frontal, radians. Yaw is uniform on [yaw_min, yaw_max)."""

    yaw_min: float = -math.pi
    yaw_max: float = math.pi
    pitch_max: float = math.radians(15.0)


HEAD_PROXY_AXES = (0.19, 0.25, 0.22)
"""Semi-axes (x, y, z) of the ellipsoid that stands for a head when measuring view overlap: the
visible region of a typical PanoHead head, a little smaller than the [-0.5, 0.5] box."""


def sample_poses(n: int, generator: torch.Generator, poses: PoseRange = PoseRange()) -> Tensor:
    """n random camera vectors (n, 25) from the training distribution (full 360° yaw)."""
    u = torch.rand(n, 2, generator=generator)
    yaw = poses.yaw_min + (poses.yaw_max - poses.yaw_min) * u[:, 0]
    pitch = (2 * u[:, 1] - 1) * poses.pitch_max
    return camera_vector(yaw_pitch_pose(yaw, pitch))


def _ray_ellipsoid(origins: Tensor, dirs: Tensor, axes: Tensor) -> tuple[Tensor, Tensor]:
    """First hit of rays with the origin-centred ellipsoid: points (..., 3), hit mask (...)."""
    o, d = origins / axes, dirs / axes
    a = (d * d).sum(-1)
    b = 2 * (o * d).sum(-1)
    c = (o * o).sum(-1) - 1
    disc = b * b - 4 * a * c
    hit = disc > 0
    t = (-b - disc.clamp_min(0).sqrt()) / (2 * a)
    hit = hit & (t > 0)
    return origins + t.unsqueeze(-1) * dirs, hit


def proxy_surface_points(c: Tensor, resolution: int = 64, axes=HEAD_PROXY_AXES) -> tuple[Tensor, Tensor, Tensor]:
    """Surface points of the head proxy seen by camera ``c`` (1, 25) through a pixel grid.

    Returns points (M, 3), outward normals (M, 3) and the flat pixel indices (M,) of the head
    pixels at ``resolution``². Pixel centres at ((j + ½)/R, (i + ½)/R), as PanoHead's ray sampler.
    """
    cam2world, K = split_camera_vector(c)
    ax = torch.tensor(axes, dtype=c.dtype)
    r = (torch.arange(resolution, dtype=c.dtype) + 0.5) / resolution
    v, u = torch.meshgrid(r, r, indexing="ij")
    x = (u - K[0, 0, 2]) / K[0, 0, 0]
    y = (v - K[0, 1, 2]) / K[0, 1, 1]
    d_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1).reshape(-1, 3)
    d = torch.nn.functional.normalize(d_cam @ cam2world[0, :3, :3].T, dim=-1)
    o = cam2world[0, :3, 3].expand_as(d)
    p, hit = _ray_ellipsoid(o, d, ax)
    idx = torch.nonzero(hit).squeeze(-1)
    p = p[idx]
    n = torch.nn.functional.normalize(p / ax**2, dim=-1)
    return p, n, idx


def view_overlap(c_first: Tensor, c_other: Tensor, resolution: int = 64, axes=HEAD_PROXY_AXES) -> Tensor:
    """Overlap of each view in ``c_other`` (K, 25) with the first view ``c_first`` (1, 25).

    Definition: the share of the first view's head pixels whose surface point (on the convex head
    proxy, :data:`HEAD_PROXY_AXES`) is also visible in view i — it faces camera i (n · (C_i - p) > 0,
    which on a convex surface is the same as being unoccluded) and projects inside view i's image.
    Pixel-weighted, because the projection loss is a per-pixel average. Returns (K,) in [0, 1].
    """
    p, n, _ = proxy_surface_points(c_first, resolution, axes)
    cam2world, K = split_camera_vector(c_other)
    R, t = world_to_camera(cam2world)
    centers = cam2world[:, :3, 3]
    facing = ((centers[:, None, :] - p[None]) * n[None]).sum(-1) > 0  # (K, M)
    pc = torch.einsum("kij,mj->kmi", R, p) + t[:, None, :]
    z = pc[..., 2]
    uv = torch.einsum("kij,kmj->kmi", K, pc)[..., :2] / z.clamp_min(1e-8).unsqueeze(-1)
    inside = (z > 0) & (uv >= 0).all(-1) & (uv <= 1).all(-1)
    return (facing & inside).float().mean(-1)


def sample_overlapping_views(
    k: int,
    generator: torch.Generator,
    min_overlap: float = 0.7,
    poses: PoseRange = PoseRange(),
    max_yaw_offset: float = math.radians(45.0),
    max_pitch_offset: float = math.radians(10.0),
    resolution: int = 64,
) -> Tensor:
    """k camera vectors (k, 25): the first from ``poses``, the others each overlapping it by more
    than ``min_overlap`` (see :func:`view_overlap`).

    Views 1..k-1 are the first view's yaw/pitch plus offsets drawn uniformly within
    ±``max_yaw_offset``/±``max_pitch_offset``; a draw that misses the bound is rejected and redrawn
    with the offsets halved, so the loop always ends (zero offset overlaps fully).
    """
    u = torch.rand(2, generator=generator)
    yaw0 = poses.yaw_min + (poses.yaw_max - poses.yaw_min) * u[0]
    pitch0 = (2 * u[1] - 1) * poses.pitch_max
    first = camera_vector(yaw_pitch_pose(yaw0, pitch0))
    views = [first]
    for _ in range(k - 1):
        scale = 1.0
        while True:
            off = (2 * torch.rand(2, generator=generator) - 1) * scale
            cand = camera_vector(
                yaw_pitch_pose(yaw0 + off[0] * max_yaw_offset, pitch0 + off[1] * max_pitch_offset)
            )
            if view_overlap(first, cand, resolution)[0] > min_overlap:
                views.append(cand)
                break
            scale *= 0.5
    return torch.cat(views, dim=0)


def orbit_poses(views: int, pitch: float = 0.0, yaw0: float = 0.0) -> Tensor:
    """``views`` camera vectors (views, 25) with yaw spread evenly over 360° starting at ``yaw0``."""
    yaw = yaw0 + torch.arange(views, dtype=torch.float32) * (2 * math.pi / views)
    return camera_vector(yaw_pitch_pose(yaw, torch.full_like(yaw, pitch)))


def standard_views(seed: int, views: int = 5, pitch_max: float = math.radians(15.0)) -> Tensor:
    """The standard evaluation cameras of one latent seed: (views, 25).

    Yaw spread evenly over 360° with a per-seed random start, pitch uniform within ±pitch_max,
    both drawn from ``torch.Generator().manual_seed(seed)`` (DESIGN.md's standard set: seeds
    1000–1099, 5 views each).
    """
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(1, generator=g) * (2 * math.pi / views)
    yaw = start + torch.arange(views, dtype=torch.float32) * (2 * math.pi / views)
    pitch = (2 * torch.rand(views, generator=g) - 1) * pitch_max
    return camera_vector(yaw_pitch_pose(yaw, pitch))
