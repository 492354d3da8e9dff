"""PNG previews without a GPU rasteriser: z-buffered point splats of meshes and strands.

Marching-cubes meshes have a vertex about every voxel, so splatting the vertices (plus the face
centroids for coarse meshes) with a 1–2 px footprint and a z-buffer gives a closed-looking,
Lambert-shaded surface; strands are splatted as densely resampled polylines. Cameras are PanoHead
25-vectors (geometry/cameras.py), so previews line up with the teacher's renders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from panohair.extract.mesh import vertex_normals
from panohair.geometry.cameras import camera_centers, orbit_poses
from panohair.geometry.projection import (
    angle_to_rgb,
    project_orientations,
    project_points,
)

__all__ = ["MeshSplat", "mesh_samples", "mesh_splat", "orientation_colours", "paint", "preview_cameras", "render_mesh",
           "render_strands", "splat", "splat_owners", "strand_samples"]

BACKGROUND = 1.0
LIGHT = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])


def preview_cameras(views: int = 4, pitch: float = -0.15) -> torch.Tensor:
    """(views, 25) cameras spread over 360° of yaw, starting frontal."""
    return orbit_poses(views, pitch=pitch)


def splat_owners(points: np.ndarray, camera: torch.Tensor, resolution: int, radius: int = 1) -> np.ndarray:
    """For each pixel of an S × S image (S = resolution), the index of the nearest point of
    points (M, 3) seen by camera (25,) whose (2·radius+1)² footprint covers it, or −1: (S·S,)
    int64, row-major. Points behind the camera or whose own pixel is outside the image are
    dropped; equal depths go to the lower index.

    One depth sort, then a scatter-min of depth ranks per footprint offset (torch's
    ``scatter_reduce``): a few times faster than ``np.minimum.at`` on depths followed by a second
    pass to find the winner (``benchmarks/previews.py``), and exact by construction.
    """
    s = resolution
    owner = np.full(s * s, -1, np.int64)
    if len(points) == 0:
        return owner
    uv, z = project_points(torch.as_tensor(points, dtype=torch.float32)[None], camera[None].float(), s)
    uv, z = uv[0], z[0]
    px = torch.floor(uv).to(torch.int64)
    ok = (z > 0) & torch.isfinite(uv).all(-1) & ((px >= 0) & (px < s)).all(-1)
    idx = torch.nonzero(ok).squeeze(-1)
    order = idx[torch.argsort(z[idx], stable=True)]  # nearest first; ties keep index order
    col, row = px[order, 0], px[order, 1]
    pixel = row * s + col
    rank = torch.arange(len(order))
    # One spare bin past the image takes the footprint pixels that fall off it, so that every
    # offset scatters all points (no boolean gathers, which were most of the time).
    best = torch.full((s * s + 1,), len(order), dtype=torch.int64)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            inside = (col + dx >= 0) & (col + dx < s) & (row + dy >= 0) & (row + dy < s)
            best.scatter_reduce_(0, torch.where(inside, pixel + (dy * s + dx), s * s), rank, reduce="amin")
    best = best[:-1]
    hit = best < len(order)
    owner[hit.numpy()] = order[best[hit]].numpy()
    return owner


def paint(owner: np.ndarray, colours: np.ndarray, resolution: int, background: float = BACKGROUND) -> np.ndarray:
    """(S, S, 3) float32 image: pixel i takes colours[owner[i]] (colours (M, 3)), the background
    where owner is −1."""
    img = np.full((resolution * resolution, 3), background, np.float32)
    hit = owner >= 0
    img[hit] = np.asarray(colours, np.float32)[owner[hit]]
    return img.reshape(resolution, resolution, 3)


def splat(points: np.ndarray, colours: np.ndarray, camera: torch.Tensor, resolution: int,
          radius: int = 1, background: float = BACKGROUND) -> np.ndarray:
    """Z-buffered splat of points (M, 3) with colours (M, 3) in [0, 1] seen by camera (25,):
    (S, S, 3) float image, nearest point wins each pixel of its (2·radius+1)² footprint."""
    return paint(splat_owners(points, camera, resolution, radius), colours, resolution, background)


@dataclass
class MeshSplat:
    """A mesh splatted once for one camera, to be painted with any number of vertex colourings
    (the previews draw the same head four ways).

    owner (S·S,): per pixel, −1 or a sample index: k < len(vertex) is vertex ``vertex[k]`` (a
    vertex facing the camera), k ≥ len(vertex) the centroid of face k − len(vertex) (face
    centroids fill the gaps of coarse meshes); shade (V,) the Lambert factor per vertex.
    """

    owner: np.ndarray
    vertex: np.ndarray
    faces: np.ndarray
    shade: np.ndarray
    resolution: int

    def image(self, colours: np.ndarray | None = None) -> np.ndarray:
        """(S, S, 3): the mesh with per-vertex colours (V, 3) (default light grey), shaded; a face
        centroid takes the mean of its vertices' shaded colours."""
        s = self.resolution
        img = np.full((s * s, 3), BACKGROUND, np.float32)
        base = (np.full((len(self.shade), 3), 0.8, np.float32) if colours is None
                else np.asarray(colours, np.float32))
        lit = base * self.shade[:, None]
        nv = len(self.vertex)
        on_vertex = (self.owner >= 0) & (self.owner < nv)
        on_face = self.owner >= nv
        img[on_vertex] = lit[self.vertex[self.owner[on_vertex]]]
        img[on_face] = lit[self.faces[self.owner[on_face] - nv]].mean(1)
        return img.reshape(s, s, 3)


def mesh_samples(vertices: np.ndarray, faces: np.ndarray, camera: torch.Tensor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a mesh (V, 3), (F, 3) is drawn from for camera (25,): sample points (K + F, 3) — its
    vertices facing the camera, then every face centroid —, the facing vertices' indices (K,) and
    the Lambert factor per vertex (V,)."""
    n = vertex_normals(vertices, faces)
    eye = camera_centers(camera[None].float())[0].numpy()
    view = eye - vertices
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    facing = np.nonzero((n * view).sum(1) > -0.05)[0]  # back faces of a closed mesh are hidden anyway
    shade = 0.35 + 0.65 * np.clip(np.abs(n @ LIGHT), 0, 1)
    return np.concatenate([vertices[facing], vertices[faces].mean(1)]), facing, shade


def mesh_splat(vertices: np.ndarray, faces: np.ndarray, camera: torch.Tensor, resolution: int = 256) -> MeshSplat:
    """Splat a mesh (V, 3), (F, 3) for camera (25,): its :func:`mesh_samples` with a 5 × 5 px
    footprint (see :class:`MeshSplat`)."""
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0:
        return MeshSplat(np.full(resolution * resolution, -1, np.int64), np.zeros(0, np.int64), faces,
                         np.zeros(len(vertices)), resolution)
    pts, facing, shade = mesh_samples(vertices, faces, camera)
    return MeshSplat(splat_owners(pts, camera, resolution, radius=2), facing, faces, shade, resolution)


def render_mesh(vertices: np.ndarray, faces: np.ndarray, camera: torch.Tensor, resolution: int = 256,
                colours: np.ndarray | None = None) -> np.ndarray:
    """Lambert-shaded splat of a mesh (per-vertex colours, default light grey): (S, S, 3)."""
    return mesh_splat(vertices, faces, camera, resolution).image(colours)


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


def strand_samples(points: np.ndarray, camera: torch.Tensor, head: tuple[np.ndarray, np.ndarray] | None = None,
                   max_strands: int = 4000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """What :func:`render_strands` splats: points (M, 3) and colours (M, 3) — up to
    ``max_strands`` of the strands (R, L, 3), 4 samples per segment coloured by its projected
    direction, then the optional head mesh's vertices and face centroids in grey."""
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
    return pts, colours


def render_strands(points: np.ndarray, camera: torch.Tensor, resolution: int = 256,
                   head: tuple[np.ndarray, np.ndarray] | None = None, max_strands: int = 4000,
                   seed: int = 0) -> np.ndarray:
    """Strands (R, L, 3) as polylines coloured by their projected direction, over an optional
    head mesh (vertices, faces) drawn in grey: (S, S, 3)."""
    pts, colours = strand_samples(points, camera, head, max_strands, seed)
    return splat(pts, colours, camera, resolution, radius=1)
