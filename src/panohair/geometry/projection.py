"""Projection of points, labels and hair orientations into PanoHead images, batched.

Conventions (see ``shared/DESIGN.md`` and ``shared/reference/hair_orientation.md``):

- Cameras are PanoHead's (N, 25) vectors (:mod:`panohair.geometry.cameras`): cam2world 4x4
  row-major with OpenCV axes (x right, y down, z forward), then the normalised intrinsics K
  (focal in image widths, principal point 0.5). Normalised image coordinates are K applied to the
  camera-frame point; the image spans [0, 1]².
- Pixel coordinates are (u, v) = (column, row) = S · (normalised coordinates) for an S x S image.
  Pixel (row i, column j) covers [j, j + 1) x [i, i + 1) and has its centre at (j + ½, i + ½),
  i.e. at ((j + ½)/S, (i + ½)/S) in normalised coordinates, as PanoHead's ray sampler. The pixel a
  point falls into is (floor(v), floor(u)).
- A 2D orientation is θ ∈ [0, π) for the undirected image direction (sin θ, cos θ) with x = column
  and y = row (down): θ = 0 is a vertical strand, θ = π/2 a horizontal one.
- The doubled-angle vector of θ is (cos 2θ, sin 2θ): a unit vector that is the same for θ and
  θ + π, so it can be averaged, interpolated and compared without wraps.
- Angular error is min(|Δ|, |Δ − π|, |Δ + π|) (:func:`orientation_error`, the one definition).

Every function takes tensors on any device and of any float dtype (cameras are cast to the
points' dtype and device) and is differentiable where the docstring says so.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.geometry.cameras import split_camera_vector, world_to_camera

__all__ = [
    "angle_to_rgb",
    "angles_to_doubled",
    "doubled_to_angles",
    "image_line_directions",
    "inside_image",
    "orientation_error",
    "orientation_legend",
    "pixel_centers",
    "project_orientations",
    "project_orientations_doubled",
    "project_points",
    "project_points_normalized",
    "resample_orientation",
    "sample_image",
    "splat_to_image",
    "to_camera_frame",
    "with_legend",
]

_Z_EPS = 1e-12


def _safe_norm(v: Tensor, dim: int = -1, keepdim: bool = False) -> Tensor:
    """Euclidean norm whose gradient is finite (zero) at the zero vector."""
    sq = (v * v).sum(dim=dim, keepdim=keepdim)
    return sq.clamp_min(torch.finfo(v.dtype).tiny).sqrt()


def _safe_normalize(v: Tensor, dim: int = -1) -> Tensor:
    return v / _safe_norm(v, dim=dim, keepdim=True)


def _check_points(points: Tensor, name: str = "points") -> None:
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (N, M, 3), got {tuple(points.shape)}")


def _camera(c: Tensor, like: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """R (N, 3, 3), t (N, 3), K (N, 3, 3) of camera vectors, in ``like``'s dtype and device."""
    cam2world, K = split_camera_vector(c.to(like))
    R, t = world_to_camera(cam2world)
    return R, t, K


# --------------------------------------------------------------------------------------------
# Points
# --------------------------------------------------------------------------------------------

def to_camera_frame(points: Tensor, c: Tensor) -> Tensor:
    """World points (N, M, 3) → camera-frame points (N, M, 3) (OpenCV axes, z = depth).

    ``c`` is (N, 25); a batch of 1 on either side broadcasts. Differentiable in both.
    """
    _check_points(points)
    R, t, _ = _camera(c, points)
    return points @ R.transpose(-1, -2) + t[:, None, :]


def _perspective(p_cam: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    z = p_cam[..., 2]
    z_safe = torch.where(z.abs() < _Z_EPS, torch.copysign(torch.full_like(z, _Z_EPS), z), z)
    uv = (p_cam @ K.transpose(-1, -2))[..., :2] / z_safe.unsqueeze(-1)
    return uv, z


def project_points_normalized(points: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """Project world points into normalised image coordinates.

    points: (N, M, 3) world; c: (N, 25) camera vectors (a batch of 1 on either side broadcasts).
    Returns uv (N, M, 2) = (column, row) in units of the image width (the image is [0, 1]²; pixel
    (i, j) of an S² image has its centre at ((j + ½)/S, (i + ½)/S)), and depth z (N, M) along the
    optical axis. Points with z ≤ 0 are behind the camera: their uv is meaningless (finite; z is
    kept away from 0 only to avoid inf) and callers must mask them with ``z > 0``.
    Differentiable w.r.t. points and c.
    """
    _check_points(points)
    R, t, K = _camera(c, points)
    p_cam = points @ R.transpose(-1, -2) + t[:, None, :]
    return _perspective(p_cam, K)


def project_points(points: Tensor, c: Tensor, resolution: int) -> tuple[Tensor, Tensor]:
    """Project world points into pixel coordinates of an S x S image (S = ``resolution``).

    points: (N, M, 3) world; c: (N, 25). Returns uv (N, M, 2) = (column, row) in pixels with
    u = S·(f_x x/z + c_x) (pixel centres at integer + ½; the point lies in pixel
    (floor(v), floor(u))), and depth z (N, M). Same masking rule as
    :func:`project_points_normalized`. Differentiable w.r.t. points and c.
    """
    uv, z = project_points_normalized(points, c)
    return uv * resolution, z


def inside_image(uv: Tensor, z: Tensor, resolution: int) -> Tensor:
    """Bool mask (N, M): in front of the camera (z > 0) and inside [0, S)² in pixels."""
    finite = torch.isfinite(uv).all(-1)
    return finite & (z > 0) & (uv >= 0).all(-1) & (uv < resolution).all(-1)


def pixel_centers(resolution: int, dtype=torch.float32, device=None) -> Tensor:
    """Pixel centres (S·S, 2) in pixel units (column, row) = (j + ½, i + ½), row-major
    (flat index i·S + j)."""
    r = torch.arange(resolution, dtype=dtype, device=device) + 0.5
    rows, cols = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([cols, rows], dim=-1).reshape(-1, 2)


# --------------------------------------------------------------------------------------------
# Points ↔ images
# --------------------------------------------------------------------------------------------

def splat_to_image(
    uv: Tensor, values: Tensor, valid: Tensor | None, resolution: int
) -> tuple[Tensor, Tensor]:
    """Splat per-point values into the pixel each point falls in, averaging collisions.

    uv: (N, M, 2) pixel coordinates (column, row) as from :func:`project_points`;
    values: (N, M, C); valid: (N, M) bool (or None = all valid). Points outside [0, S)², with
    non-finite uv, or not valid are ignored (mask behind-camera points with ``z > 0`` yourself, or
    build ``valid`` with :func:`inside_image`).
    Returns image (N, C, S, S): the mean of the values that landed in each pixel (0 where none
    did), and coverage (N, 1, S, S): 1.0 where at least one point landed, else 0.0.
    Differentiable w.r.t. values (scatter-add); not w.r.t. uv (nearest-pixel assignment).
    """
    if uv.ndim != 3 or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (N, M, 2), got {tuple(uv.shape)}")
    if values.ndim != 3 or values.shape[:2] != uv.shape[:2]:
        raise ValueError(f"values must have shape (N, M, C) matching uv, got {tuple(values.shape)}")
    n, m, ch = values.shape
    s = int(resolution)
    uv = uv.detach()
    ok = torch.isfinite(uv).all(-1) & (uv >= 0).all(-1) & (uv < s).all(-1)
    if valid is not None:
        ok = ok & valid.to(torch.bool)
    uv0 = torch.where(ok.unsqueeze(-1), uv, torch.zeros_like(uv))
    col = uv0[..., 0].floor().long().clamp_(0, s - 1)
    row = uv0[..., 1].floor().long().clamp_(0, s - 1)
    batch = torch.arange(n, device=uv.device).unsqueeze(-1)
    flat = (batch * (s * s) + row * s + col).reshape(-1)
    okf = ok.reshape(-1)
    src = torch.where(ok.unsqueeze(-1), values, torch.zeros((), dtype=values.dtype, device=values.device))
    sums = torch.zeros(n * s * s, ch, dtype=values.dtype, device=values.device)
    sums = sums.index_add(0, flat, src.reshape(-1, ch))
    counts = torch.zeros(n * s * s, dtype=values.dtype, device=values.device)
    counts = counts.index_add(0, flat, okf.to(values.dtype))
    image = sums / counts.clamp_min(1).unsqueeze(-1)
    image = image.reshape(n, s, s, ch).permute(0, 3, 1, 2)
    coverage = (counts > 0).to(values.dtype).reshape(n, 1, s, s)
    return image, coverage


def sample_image(
    image: Tensor, uv: Tensor, mode: str = "nearest", padding_mode: str = "zeros"
) -> Tensor:
    """Read an image at pixel coordinates.

    image: (N, C, H, W); uv: (N, M, 2) pixel coordinates (column, row), pixel centres at
    integer + ½. Returns (N, M, C).

    - ``nearest``: the pixel the point falls in, (floor(v), floor(u)), exactly the pixel
      :func:`splat_to_image` assigns; points outside the image read 0 (``zeros``) or the
      nearest edge pixel (``border``).
    - ``bilinear``: ``grid_sample`` with ``align_corners=False`` and grid = 2·uv/(W, H) − 1, so a
      pixel centre reads exactly that pixel.

    Differentiable w.r.t. image (both modes) and uv (bilinear only). Angle maps must be sampled
    with ``nearest`` or as doubled-angle vectors, never bilinearly as raw angles.
    """
    if image.ndim != 4:
        raise ValueError(f"image must have shape (N, C, H, W), got {tuple(image.shape)}")
    if uv.ndim != 3 or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (N, M, 2), got {tuple(uv.shape)}")
    if padding_mode not in ("zeros", "border"):
        raise ValueError(f"padding_mode must be 'zeros' or 'border', got {padding_mode!r}")
    n, ch, h, w = image.shape
    uv = uv.to(device=image.device)
    if mode == "nearest":
        uvd = uv.detach()
        finite = torch.isfinite(uvd).all(-1)
        uvd = torch.where(finite.unsqueeze(-1), uvd, torch.full_like(uvd, -1.0))
        col = uvd[..., 0].floor()
        row = uvd[..., 1].floor()
        inside = finite & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        col = col.clamp(0, w - 1).long()
        row = row.clamp(0, h - 1).long()
        flat = (row * w + col)  # (N, M)
        if flat.shape[0] != n:
            flat = flat.expand(n, -1)
            inside = inside.expand(n, -1)
        out = image.reshape(n, ch, h * w).gather(2, flat.unsqueeze(1).expand(-1, ch, -1))
        out = out.transpose(1, 2)  # (N, M, C)
        if padding_mode == "zeros":
            out = out * inside.unsqueeze(-1).to(out.dtype)
        return out
    if mode == "bilinear":
        scale = torch.tensor([w, h], dtype=image.dtype, device=image.device)
        grid = (2 * uv.to(image.dtype) / scale - 1).unsqueeze(2)  # (N, M, 1, 2)
        if grid.shape[0] != n:
            grid = grid.expand(n, -1, -1, -1)
        out = F.grid_sample(image, grid, mode="bilinear", padding_mode=padding_mode,
                            align_corners=False)  # (N, C, M, 1)
        return out[..., 0].transpose(1, 2)
    raise ValueError(f"mode must be 'nearest' or 'bilinear', got {mode!r}")


# --------------------------------------------------------------------------------------------
# 3D orientation → 2D angle (Plücker lines)
# --------------------------------------------------------------------------------------------

def _direction_eps(dtype: torch.dtype, eps: float | None) -> float:
    return 10 * torch.finfo(dtype).eps if eps is None else float(eps)


def image_line_directions(points: Tensor, dirs: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """Image direction of the projected 3D line through each point, by Plücker coordinates.

    points: (N, M, 3) world positions p; dirs: (N, M, 3) world directions o (any length, any
    sign); c: (N, 25) (a batch of 1 on either side broadcasts).

    With p_c = R p + t, o_c = R o (here both normalised to unit length), the line's moment is
    m_c = p_c × o_c, the image line l = K⁻ᵀ m_c = (a, b, c') and its direction (du, dv) ∝ (b, −a).
    The result is scaled by sqrt(|f_x f_y|) to be dimensionless: |(du, dv)| ≤ ~sin γ. For points
    in front of the camera (du, dv) is a positive multiple of the Jacobian of the projection
    applied to o_c, i.e. it points the way p moves in the image when it moves along +o; it is
    independent of the image resolution (pixels and normalised units give the same direction).

    Returns d (N, M, 2) = (du, dv) (column, row) and weight (N, M) = sin γ ∈ [0, 1], γ the angle
    between the line and the viewing ray through p: ‖p_c × o_c‖ / (‖p_c‖ ‖o_c‖).

    Degenerate case: a line through the camera centre (o_c ∥ p_c) projects to a point; then
    m_c = 0, d = 0 and weight = 0, and the angle is undefined. This function stays finite there
    (gradients included); the angle functions below return θ = 0 for such lines, and losses must
    be weighted by ``weight`` (or masked where it is below a threshold such as 0.05).
    Differentiable w.r.t. points, dirs and c.
    """
    _check_points(points)
    _check_points(dirs, "dirs")
    R, t, K = _camera(c, points)
    p_c = points @ R.transpose(-1, -2) + t[:, None, :]
    o_c = dirs.to(points) @ R.transpose(-1, -2)
    m = torch.linalg.cross(_safe_normalize(p_c), _safe_normalize(o_c), dim=-1)
    weight = _safe_norm(m).clamp(max=1.0)
    weight = torch.where(weight <= torch.finfo(weight.dtype).tiny ** 0.5 * 2,
                         torch.zeros_like(weight), weight)
    Kinv = torch.linalg.inv(K)  # (N, 3, 3)
    line = m @ Kinv  # row form of l = K^-T m
    scale = (K[:, 0, 0] * K[:, 1, 1]).abs().sqrt()[:, None]
    d = torch.stack([line[..., 1], -line[..., 0]], dim=-1) * scale.unsqueeze(-1)
    return d, weight


def project_orientations(
    points: Tensor, dirs: Tensor, c: Tensor, eps: float | None = None
) -> tuple[Tensor, Tensor]:
    """Project 3D line orientations at 3D points to 2D angles (Plücker form).

    points, dirs: (N, M, 3) world; c: (N, 25). Returns theta (N, M) ∈ [0, π) with
    θ = atan2(du, dv) mod π for the image direction (du, dv) of :func:`image_line_directions`
    (the convention (sin θ, cos θ), x = column, y = row down), and weight (N, M) = sin γ.
    Invariant to o → −o and to the length of o.

    Degenerate lines (|(du, dv)| < ``eps``, default 10·machine epsilon of the dtype; these are the
    lines through the camera centre, weight ≈ 0) get θ = 0 with zero gradient, so θ and its
    gradients are always finite. Elsewhere ∂θ is bounded by 1/eps; weight·∂θ stays O(1).
    θ jumps at the wrap 0 ≡ π: for losses prefer :func:`project_orientations_doubled` or
    :func:`orientation_error`. Differentiable w.r.t. points, dirs and c.
    """
    d, weight = image_line_directions(points, dirs, c)
    e = _direction_eps(d.dtype, eps)
    degenerate = (d * d).sum(-1) < e * e
    du = torch.where(degenerate, torch.zeros_like(d[..., 0]), d[..., 0])
    dv = torch.where(degenerate, torch.ones_like(d[..., 1]), d[..., 1])
    theta = torch.remainder(torch.atan2(du, dv), math.pi)
    theta = torch.where(theta >= math.pi, theta - math.pi, theta)
    return theta, weight


def project_orientations_doubled(
    points: Tensor, dirs: Tensor, c: Tensor, eps: float | None = None
) -> tuple[Tensor, Tensor]:
    """Projected 2D orientations as unit doubled-angle vectors, without atan2.

    points, dirs: (N, M, 3) world; c: (N, 25). Returns v (N, M, 2) = (cos 2θ, sin 2θ) computed as
    ((dv² − du²), 2 du dv) / (du² + dv²) from :func:`image_line_directions`, and weight (N, M).
    Smooth everywhere except at degenerate lines (handled as in :func:`project_orientations`:
    v = (1, 0), zero gradient). Use with doubled-angle targets (:func:`angles_to_doubled`) in
    losses such as ½‖v − v̂‖² = 2 sin²Δ, which have no wraps.
    """
    d, weight = image_line_directions(points, dirs, c)
    e = _direction_eps(d.dtype, eps)
    sq = (d * d).sum(-1)
    degenerate = sq < e * e
    du = torch.where(degenerate, torch.zeros_like(d[..., 0]), d[..., 0])
    dv = torch.where(degenerate, torch.ones_like(d[..., 1]), d[..., 1])
    n2 = du * du + dv * dv
    v = torch.stack([(dv * dv - du * du) / n2, 2 * du * dv / n2], dim=-1)
    return v, weight


# --------------------------------------------------------------------------------------------
# Angles: error, doubled-angle vectors, resampling
# --------------------------------------------------------------------------------------------

def orientation_error(theta_a: Tensor | float, theta_b: Tensor | float) -> Tensor:
    """π-ambiguous angular error between undirected 2D orientations (radians), broadcast.

    e = |((Δ + π/2) mod π) − π/2| with Δ = θ_a − θ_b, equal to min(|Δ|, |Δ − π|, |Δ + π|) for
    reduced inputs and correct for unreduced ones. Values in [0, π/2]; symmetric; π-periodic in
    each argument; 0 iff the two angles describe the same line. This is THE definition used by the
    metrics (L_proj) and tests. Differentiable except where e = 0 or e = π/2.
    """
    if not isinstance(theta_a, Tensor) and not isinstance(theta_b, Tensor):
        theta_a = torch.as_tensor(theta_a, dtype=torch.get_default_dtype())
    delta = theta_a - theta_b
    if not delta.is_floating_point():
        delta = delta.to(torch.get_default_dtype())
    half = math.pi / 2
    r = torch.remainder(delta + half, math.pi)
    return (r - half).abs().clamp(max=half)


def angles_to_doubled(theta: Tensor, dim: int = -1) -> Tensor:
    """θ (...) → unit doubled-angle vectors (cos 2θ, sin 2θ) stacked along ``dim``."""
    return torch.stack([torch.cos(2 * theta), torch.sin(2 * theta)], dim=dim)


def doubled_to_angles(v: Tensor, dim: int = -1) -> Tensor:
    """Doubled-angle vectors (size 2 along ``dim``; any length) → θ ∈ [0, π).

    θ = ½ atan2(v₁, v₀) mod π. The zero vector gives θ = 0. Use ``v.norm(dim=dim)`` for the
    coherence/strength.
    """
    c2, s2 = v.unbind(dim)
    theta = torch.remainder(0.5 * torch.atan2(s2, c2), math.pi)
    return torch.where(theta >= math.pi, theta - math.pi, theta)


def resample_orientation(
    theta: Tensor,
    size: int | tuple[int, int],
    weight: Tensor | None = None,
    mode: str = "area",
) -> tuple[Tensor, Tensor]:
    """Resample an orientation map as doubled-angle vectors (never raw angles).

    theta: (N, H, W) angles; size: output S (square) or (h, w); weight: optional (N, H, W)
    non-negative per-pixel weight (e.g. Gabor confidence × hair mask). mode: ``area`` (box average
    over the source pixels each output pixel covers; for downsampling, e.g. 512² → 256²) or
    ``bilinear`` (align_corners=False, antialiased when downsampling).

    Each pixel becomes w·(cos 2θ, sin 2θ); the field is resampled and converted back.
    Returns theta (N, h, w) ∈ [0, π) and strength (N, h, w) = length of the resampled weighted
    vector: the coherence of the averaged orientations in [0, 1] (1 = all agree) when weight is
    None, and mean weight × coherence otherwise (0 where all weights are 0; θ = 0 there).
    Differentiable w.r.t. theta and weight.
    """
    if theta.ndim != 3:
        raise ValueError(f"theta must have shape (N, H, W), got {tuple(theta.shape)}")
    out_size = (int(size), int(size)) if isinstance(size, int) else (int(size[0]), int(size[1]))
    v = angles_to_doubled(theta, dim=1)  # (N, 2, H, W)
    if weight is not None:
        if weight.shape != theta.shape:
            raise ValueError(f"weight must match theta {tuple(theta.shape)}, got {tuple(weight.shape)}")
        v = v * weight.to(v).unsqueeze(1)
    if mode == "area":
        r = F.adaptive_avg_pool2d(v, out_size)
    elif mode == "bilinear":
        down = out_size[0] < theta.shape[1] or out_size[1] < theta.shape[2]
        r = F.interpolate(v, size=out_size, mode="bilinear", align_corners=False, antialias=down)
    else:
        raise ValueError(f"mode must be 'area' or 'bilinear', got {mode!r}")
    strength = _safe_norm(r, dim=1)
    strength = torch.where(strength <= torch.finfo(r.dtype).tiny ** 0.5 * 2,
                           torch.zeros_like(strength), strength)
    return doubled_to_angles(r, dim=1), strength


# --------------------------------------------------------------------------------------------
# Visualisation
# --------------------------------------------------------------------------------------------

def angle_to_rgb(theta: Tensor, weight: Tensor | None = None) -> Tensor:
    """Colour-wheel image of π-periodic angles: hue = 2θ (θ and θ + π share a colour).

    theta: (...) radians (any range); weight: optional (...) in [0, 1] used as brightness
    (clamped). Returns RGB (..., 3) float in [0, 1], channels last; write a PNG with
    ``(rgb * 255).round().to(torch.uint8)``. θ = 0 (vertical) is red, π/6 yellow, π/3 green,
    π/2 (horizontal) cyan, 2π/3 blue, 5π/6 magenta.
    """
    hue = torch.remainder(torch.as_tensor(theta) / math.pi, 1.0) * 6.0  # hue fraction × 6
    value = torch.ones_like(hue) if weight is None else weight.to(hue).clamp(0, 1)
    chans = []
    for n in (5.0, 3.0, 1.0):
        k = torch.remainder(n + hue, 6.0)
        x = torch.minimum(torch.minimum(k, 4.0 - k), torch.ones_like(k)).clamp_min(0)
        chans.append(value * (1 - x))
    return torch.stack(chans, dim=-1)


def orientation_legend(
    size: int = 64,
    inner: float = 0.45,
    background: float = 1.0,
    dtype=torch.float32,
    device=None,
) -> Tensor:
    """Legend for :func:`angle_to_rgb`: a ring in which each pixel shows the colour of the
    orientation pointing from the image centre to it.

    A pixel at offset (x, y) (column, row down) from the centre gets θ = atan2(x, y) mod π, so the
    colour along any line through the centre is the colour of that line's orientation. The ring
    spans radii [inner, 1) × size/2; outside it the image is ``background`` (grey level).
    Returns (size, size, 3) float in [0, 1], channels last.
    """
    c = pixel_centers(size, dtype=dtype, device=device).reshape(size, size, 2) - size / 2
    x, y = c[..., 0], c[..., 1]
    r = torch.sqrt(x * x + y * y) / (size / 2)
    theta = torch.remainder(torch.atan2(x, y), math.pi)
    rgb = angle_to_rgb(theta)
    ring = ((r >= inner) & (r < 1.0)).unsqueeze(-1)
    return torch.where(ring, rgb, torch.full_like(rgb, background))


def with_legend(rgb: Tensor, fraction: float = 0.2) -> Tensor:
    """An orientation image (H, W, 3) with :func:`orientation_legend` inset in its top-right corner
    (on a black ring background, as the hair-masked maps)."""
    h, w, _ = rgb.shape
    size = max(16, int(min(h, w) * fraction))
    legend = orientation_legend(size, background=0.0, dtype=rgb.dtype, device=rgb.device)
    out = rgb.clone()
    out[2: 2 + size, w - size - 2: w - 2] = legend
    return out
