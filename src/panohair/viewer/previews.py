"""PNG previews without a GPU rasteriser: z-buffered point splats of meshes and strands.

Marching-cubes meshes have a vertex about every voxel, so splatting the vertices (plus the face
centroids for coarse meshes) with a 1–2 px footprint and a z-buffer gives a closed-looking,
Lambert-shaded surface; strands are splatted as densely resampled polylines. Cameras are PanoHead
25-vectors (geometry/cameras.py), so previews line up with the teacher's renders.
"""

from __future__ import annotations

import numpy as np
import torch

from panohair.extract.mesh import vertex_normals
from panohair.geometry.cameras import camera_centers, orbit_poses
from panohair.geometry.projection import (
    angle_to_rgb,
    project_orientations,
    project_points,
)

__all__ = ["orientation_colours", "preview_cameras", "render_mesh", "render_strands", "splat"]

BACKGROUND = 1.0
LIGHT = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])


def preview_cameras(views: int = 4, pitch: float = -0.15) -> torch.Tensor:
    """(views, 25) cameras spread over 360° of yaw, starting frontal."""
    return orbit_poses(views, pitch=pitch)


def splat(points: np.ndarray, colours: np.ndarray, camera: torch.Tensor, resolution: int,
          radius: int = 1, background: float = BACKGROUND) -> np.ndarray:
    """Z-buffered splat of points (M, 3) with colours (M, 3) in [0, 1] seen by camera (25,):
    (S, S, 3) float image, nearest point wins each pixel of its (2·radius+1)² footprint."""
    s = resolution
    img = np.full((s * s, 3), background, np.float32)
    if len(points) == 0:
        return img.reshape(s, s, 3)
    uv, z = project_points(torch.as_tensor(points, dtype=torch.float32)[None], camera[None].float(), s)
    uv, z = uv[0].numpy(), z[0].numpy()
    px = np.floor(uv).astype(np.int64)
    ok = (z > 0) & np.all((px >= 0) & (px < s), axis=1)
    px, z, col = px[ok], z[ok], np.asarray(colours, np.float32)[ok]
    depth = np.full(s * s, np.inf, np.float64)
    owner = np.full(s * s, -1, np.int64)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            q = px + np.array([dx, dy])
            inside = np.all((q >= 0) & (q < s), axis=1)
            flat = q[inside, 1] * s + q[inside, 0]
            np.minimum.at(depth, flat, z[inside])
    # second pass: each pixel takes the colour of a point at its minimum depth
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            q = px + np.array([dx, dy])
            inside = np.all((q >= 0) & (q < s), axis=1)
            idx = np.nonzero(inside)[0]
            flat = q[inside, 1] * s + q[inside, 0]
            win = z[idx] <= depth[flat] + 1e-6
            owner[flat[win]] = idx[win]
    hit = owner >= 0
    img[hit] = col[owner[hit]]
    return img.reshape(s, s, 3)


def render_mesh(vertices: np.ndarray, faces: np.ndarray, camera: torch.Tensor, resolution: int = 256,
                colours: np.ndarray | None = None) -> np.ndarray:
    """Lambert-shaded splat of a mesh (per-vertex colours, default light grey): (S, S, 3)."""
    if len(faces) == 0:
        return np.full((resolution, resolution, 3), BACKGROUND, np.float32)
    n = vertex_normals(vertices, faces)
    base = np.full((len(vertices), 3), 0.8, np.float32) if colours is None else np.asarray(colours, np.float32)
    eye = camera_centers(camera[None].float())[0].numpy()
    view = eye - vertices
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    facing = (n * view).sum(1) > -0.05  # back faces of a closed mesh are hidden anyway
    shade = 0.35 + 0.65 * np.clip(np.abs(n @ LIGHT), 0, 1)
    pts = np.concatenate([vertices[facing], vertices[faces].mean(1)])
    cols = np.concatenate([(base * shade[:, None])[facing], (base * shade[:, None])[faces].mean(1)])
    return splat(pts, cols, camera, resolution, radius=2)


def orientation_colours(vertices: np.ndarray, orientation: np.ndarray, camera: torch.Tensor,
                        hair: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex colours (V, 3) of 3D orientations projected into the camera (the colour wheel of
    the orientation maps); grey where ``hair`` < 0.5."""
    theta, _ = project_orientations(torch.as_tensor(vertices)[None].float(), torch.as_tensor(orientation)[None].float(),
                                    camera[None].float())
    rgb = angle_to_rgb(theta[0]).numpy().astype(np.float32)
    if hair is not None:
        rgb[np.asarray(hair) < 0.5] = 0.75
    return rgb


def render_strands(points: np.ndarray, camera: torch.Tensor, resolution: int = 256,
                   head: tuple[np.ndarray, np.ndarray] | None = None, max_strands: int = 4000,
                   seed: int = 0) -> np.ndarray:
    """Strands (R, L, 3) as polylines coloured by their projected direction, over an optional
    head mesh (vertices, faces) drawn in grey: (S, S, 3)."""
    rng = np.random.default_rng(seed)
    if len(points) > max_strands:
        points = points[rng.choice(len(points), max_strands, replace=False)]
    if len(points):
        # Densify: 4 samples per segment, so lines have no gaps at preview resolution.
        t = np.linspace(0, 1, 4, endpoint=False)[None, None, :, None]
        seg = points[:, :-1, None] * (1 - t) + points[:, 1:, None] * t
        pts = seg.reshape(-1, 3)
        d = np.repeat(points[:, 1:] - points[:, :-1], 4, axis=1).reshape(-1, 3)
        colours = orientation_colours(pts, d, camera) * 0.85
    else:
        pts, colours = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    if head is not None and len(head[1]):
        v, f = head
        n = vertex_normals(v, f)
        shade = 0.45 + 0.4 * np.clip(np.abs(n @ LIGHT), 0, 1)
        hv = np.concatenate([v, v[f].mean(1)])
        hc = np.concatenate([np.repeat(shade[:, None], 3, 1), np.repeat(shade[f].mean(1)[:, None], 3, 1)])
        pts = np.concatenate([pts, hv])
        colours = np.concatenate([colours, hc.astype(np.float32)])
    return splat(pts, colours, camera, resolution, radius=1)
