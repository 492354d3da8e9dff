"""Camera rays in PanoHead's conventions (reference/panohead.md §8).

A camera is PanoHead's (N, 25) vector (see :mod:`panohair.geometry.cameras`). For a resolution R
the pixel in row i, column j has its centre at u = (j + ½)/R, v = (i + ½)/R in normalised image
coordinates; its camera-space direction is

    x = (u − cx + cy·sk/fy − sk·v/fy) / fx,   y = (v − cy) / fy,   z = 1

(sk, the skew K[0, 1], is 0 for every PanoHead camera but the formula is kept), rotated to world
space by the cam2world rotation and normalised, so that a depth t is the distance along the ray.
Origins are the camera centres. Pixels are flattened row-major: pixel index = i·R + j.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from panohair.geometry.cameras import split_camera_vector

__all__ = ["RayBundle", "camera_rays", "pixel_uv", "random_pixels"]


def pixel_uv(pixels: Tensor, resolution: int, dtype: torch.dtype | None = None) -> tuple[Tensor, Tensor]:
    """Normalised pixel-centre coordinates of flat pixel indices.

    pixels: integer tensor (...) of indices i·R + j in [0, R²). Returns (u, v), each (...), with
    u = (j + ½)/R (column) and v = (i + ½)/R (row), in ``dtype`` (default: torch's default).
    """
    i = torch.div(pixels, resolution, rounding_mode="floor")
    j = pixels - i * resolution
    dtype = dtype or torch.get_default_dtype()
    u = (j.to(dtype) + 0.5) / resolution
    v = (i.to(dtype) + 0.5) / resolution
    return u, v


def camera_rays(c: Tensor, resolution: int, pixels: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """World-space rays of camera vectors ``c`` at ``resolution``².

    c: (N, 25) PanoHead camera vectors. pixels: optional (N, P) integer flat pixel indices
    (i·R + j) to cast only those rays (training renders random pixel batches); by default all
    R² pixels in row-major order. Returns origins (N, P, 3) (the camera centres, repeated) and
    unit directions (N, P, 3), with P = R² when ``pixels`` is None. Dtype and device follow ``c``.
    """
    if resolution < 1:
        raise ValueError(f"resolution must be positive, got {resolution}")
    cam2world, K = split_camera_vector(c)
    n = c.shape[0]
    if pixels is None:
        pixels = torch.arange(resolution * resolution, device=c.device).expand(n, -1)
    else:
        if pixels.ndim != 2 or pixels.shape[0] != n:
            raise ValueError(f"pixels must have shape (N, P) with N = {n}, got {tuple(pixels.shape)}")
        if pixels.dtype.is_floating_point:
            raise ValueError("pixels must be integer indices i*R + j")
        pixels = pixels.to(c.device)
    u, v = pixel_uv(pixels, resolution, c.dtype)
    fx, fy = K[:, 0, 0, None], K[:, 1, 1, None]
    cx, cy, sk = K[:, 0, 2, None], K[:, 1, 2, None], K[:, 0, 1, None]
    x = (u - cx + cy * sk / fy - sk * v / fy) / fx
    y = (v - cy) / fy
    d_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1)  # (N, P, 3)
    # cam2world · [x, y, 1, 1] − origin is the rotation applied to (x, y, 1).
    dirs = torch.einsum("nij,npj->npi", cam2world[:, :3, :3], d_cam)
    dirs = torch.nn.functional.normalize(dirs, dim=-1)
    origins = cam2world[:, None, :3, 3].expand_as(dirs).contiguous()
    return origins, dirs


def random_pixels(
    n: int, resolution: int, count: int, generator: torch.Generator | None = None, device=None
) -> Tensor:
    """``count`` distinct random flat pixel indices per camera: (n, count), int64.

    Drawn without replacement from the R² pixels, independently per camera, from ``generator``
    (any device; the result is moved to ``device``).
    """
    total = resolution * resolution
    if not 0 < count <= total:
        raise ValueError(f"count must be in [1, {total}], got {count}")
    gdev = generator.device if generator is not None else "cpu"
    keys = torch.rand(n, total, generator=generator, device=gdev)
    return keys.argsort(dim=-1)[:, :count].to(device)


@dataclass
class RayBundle:
    """Rays of a batch of cameras: origins (N, P, 3), unit dirs (N, P, 3), and the flat pixel
    indices (N, P) they were cast through at ``resolution``² (None when they are all pixels in
    row-major order)."""

    origins: Tensor
    dirs: Tensor
    resolution: int
    pixels: Tensor | None = None

    @classmethod
    def from_cameras(cls, c: Tensor, resolution: int, pixels: Tensor | None = None) -> RayBundle:
        """Rays of cameras ``c`` (N, 25), optionally only through ``pixels`` (N, P)."""
        origins, dirs = camera_rays(c, resolution, pixels)
        return cls(origins, dirs, resolution, pixels)

    def points(self, t: Tensor) -> Tensor:
        """Points at depths t (N, P, S) along the rays: (N, P, S, 3)."""
        return self.origins[..., None, :] + t[..., None] * self.dirs[..., None, :]

    def to_image(self, x: Tensor) -> Tensor:
        """Reshape per-ray values (N, R², C...) of a full bundle to (N, R, R, C...)."""
        if self.pixels is not None:
            raise ValueError("to_image needs a full-image bundle (pixels=None)")
        return x.reshape(x.shape[0], self.resolution, self.resolution, *x.shape[2:])
