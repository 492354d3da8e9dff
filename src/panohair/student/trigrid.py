"""PanoHead tri-grid sampling.

A tri-grid is three axis-aligned feature grids of shape (C, D, H, W): a 256² plane with a short
depth axis (D = 3 in PanoHead). Plane p receives the grid coordinate g = (2 / box_warp) · x of a
world point x in grid_sample's last-axis order (W, H, D):

    plane 0: (g_x, g_y, g_z)   XY plane, depth along z
    plane 1: (g_x, g_z, g_y)   XZ plane, depth along y
    plane 2: (g_y, g_z, g_x)   YZ plane, depth along x

This is PanoHead's order, not EG3D's (whose third plane duplicates XZ; using it breaks PanoHead
checkpoints). Sampling is trilinear with ``align_corners=False`` and zero padding, and the three
plane features are averaged (not concatenated). Consequences of the zero padding: features fade
to zero within one texel beyond |x| = box_warp/2 on the in-plane axes, and only at |x| = 2/3 (for
D = 3) on the depth axis.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

# Column order, into the (x, y, z) world axes, of each plane's (W, H, D) coordinates.
PLANE_AXES = ((0, 1, 2), (0, 2, 1), (1, 2, 0))


def backbone_to_trigrid(image: Tensor, channels: int = 32, depth: int = 3) -> Tensor:
    """View PanoHead's backbone output as a tri-grid.

    image: (N, 3·channels·depth, H, W), channel index 96p + 3c + d for D = 3 (plane p, feature c,
    depth d). Returns (N, 3, channels, depth, H, W), a view (no copy).
    """
    n, k, h, w = image.shape
    if k != 3 * channels * depth:
        raise ValueError(f"expected {3 * channels * depth} channels, got {k}")
    return image.view(n, 3, channels, depth, h, w)


def sampling_layout(trigrid: Tensor) -> Tensor:
    """The same tri-grid (N, 3, C, D, H, W), stored with the channels innermost.

    Values, shape and autograd are unchanged; only the strides differ (a copy, unless the tensor
    is already laid out so). ``grid_sample`` then reads a point's C features from adjacent memory
    instead of C planes apart. On CPU (``benchmarks/trigrid_sampling.py``, 2 cores): the forward
    pass 1.4x faster on lattice points in extraction order, 1.75x on random points; with the
    backward pass 1.1-1.2x. Teachers return their tri-grids in this layout; :func:`sample_trigrid`
    takes either.
    """
    if trigrid.ndim != 6:
        raise ValueError(f"a tri-grid is (N, 3, C, D, H, W), got {tuple(trigrid.shape)}")
    if trigrid.stride(2) == 1 and trigrid.permute(0, 1, 3, 4, 5, 2).is_contiguous():
        return trigrid
    return trigrid.permute(0, 1, 3, 4, 5, 2).contiguous().permute(0, 1, 5, 2, 3, 4)


def plane_coordinates(points: Tensor, box_warp: float = 1.0) -> Tensor:
    """grid_sample coordinates of world points for each plane.

    points: (N, M, 3) world coordinates. Returns (N, 3, M, 3): for plane p, (W, H, D) coordinates
    in grid_sample's [-1, 1] units.
    """
    g = points * (2.0 / box_warp)
    return torch.stack([g[..., list(ax)] for ax in PLANE_AXES], dim=1)


def sample_trigrid(trigrid: Tensor, points: Tensor, box_warp: float = 1.0) -> Tensor:
    """Mean tri-grid feature at world points.

    trigrid: (N, 3, C, D, H, W), any memory layout (:func:`sampling_layout`'s is the fast one);
    points: (N, M, 3) world coordinates. Returns (N, M, C): the average over the three planes of
    trilinear samples (zero outside). Differentiable with respect to both the tri-grid and the
    points.
    """
    n, planes, c, d, h, w = trigrid.shape
    if planes != 3:
        raise ValueError(f"a tri-grid has 3 planes, got {planes}")
    if points.ndim != 3 or points.shape[0] != n or points.shape[-1] != 3:
        raise ValueError(f"points must be (N={n}, M, 3), got {tuple(points.shape)}")
    m = points.shape[1]
    grid = plane_coordinates(points.to(trigrid.dtype), box_warp).reshape(n * 3, 1, 1, m, 3)
    out = F.grid_sample(
        trigrid.reshape(n * 3, c, d, h, w), grid, mode="bilinear", padding_mode="zeros",
        align_corners=False,
    )  # (N·3, C, 1, 1, M)
    return out.reshape(n, 3, c, m).mean(dim=1).transpose(1, 2)
