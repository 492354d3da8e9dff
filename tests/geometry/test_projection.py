"""Tests for panohair.geometry.projection: points, splatting/sampling, Plücker orientation
projection, the π-ambiguous error, doubled-angle resampling and the colour wheel."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from panohair.geometry import cameras
from panohair.geometry.projection import (
    angle_to_rgb,
    angles_to_doubled,
    doubled_to_angles,
    image_line_directions,
    inside_image,
    orientation_error,
    orientation_legend,
    pixel_centers,
    project_orientations,
    project_orientations_doubled,
    project_points,
    project_points_normalized,
    resample_orientation,
    sample_image,
    splat_to_image,
    to_camera_frame,
)

DEG = math.pi / 180


def _random_setup(n_cams: int, m: int, seed: int, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    c = cameras.sample_poses(n_cams, g).to(dtype)
    p = (torch.rand(n_cams, m, 3, generator=g, dtype=dtype) * 2 - 1) * 0.4
    o = torch.randn(n_cams, m, 3, generator=g, dtype=dtype)
    o = o / o.norm(dim=-1, keepdim=True)
    return c, p, o


def _theta_of(du: torch.Tensor, dv: torch.Tensor) -> torch.Tensor:
    """Angle of a 2D image vector (column, row) in our convention, computed independently."""
    return torch.remainder(torch.atan2(du, dv), math.pi)


def _unproject(uv_pix: torch.Tensor, depth: float, c: torch.Tensor, resolution: int) -> torch.Tensor:
    """World points (N, M, 3) at camera depth ``depth`` seen at pixel coords uv (N, M, 2)."""
    cam2world, K = cameras.split_camera_vector(c)
    uvn = uv_pix / resolution
    x = (uvn[..., 0] - K[:, None, 0, 2]) / K[:, None, 0, 0]
    y = (uvn[..., 1] - K[:, None, 1, 2]) / K[:, None, 1, 1]
    p_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1) * depth
    return p_cam @ cam2world[:, :3, :3].transpose(1, 2) + cam2world[:, None, :3, 3]


# --------------------------------------------------------------------------------------------
# project_points
# --------------------------------------------------------------------------------------------

def test_project_points_frontal_directions_and_centre():
    c = cameras.frontal_camera(1)
    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0]]])
    uv, z = project_points(pts, c, 256)
    assert torch.allclose(uv[0, 0], torch.tensor([128.0, 128.0]), atol=1e-4)
    assert torch.allclose(z[0], torch.full((3,), 2.7), atol=1e-5)
    assert uv[0, 1, 0] > 128 and abs(uv[0, 1, 1] - 128) < 1e-3  # +x world → right
    assert uv[0, 2, 1] < 128 and abs(uv[0, 2, 0] - 128) < 1e-3  # +y world (up) → up in image
    # u = S (f x / z + c_x)
    assert abs(uv[0, 1, 0].item() - 256 * (cameras.FOCAL * 0.1 / 2.7 + 0.5)) < 1e-3
    uvn, _ = project_points_normalized(pts, c)
    assert torch.allclose(uvn * 256, uv)


def test_project_points_matches_ray_sampler_pixel_centres():
    """A point on the ray through pixel (i, j) — centre ((j+½)/S, (i+½)/S) — lands at (j+½, i+½)."""
    s = 32
    c, _, _ = _random_setup(4, 1, seed=3)
    centres = pixel_centers(s, dtype=torch.float64).expand(4, -1, -1)
    cam2world, K = cameras.split_camera_vector(c)
    r = centres / s  # normalised, as a ray sampler builds them
    d_cam = torch.stack([(r[..., 0] - 0.5) / cameras.FOCAL, (r[..., 1] - 0.5) / cameras.FOCAL,
                         torch.ones_like(r[..., 0])], dim=-1)
    d = d_cam @ cam2world[:, :3, :3].transpose(1, 2)
    pts = cam2world[:, None, :3, 3] + 2.5 * d / d.norm(dim=-1, keepdim=True)
    uv, z = project_points(pts, c, s)
    assert torch.allclose(uv, centres, atol=1e-9)
    assert (z > 0).all()
    assert inside_image(uv, z, s).all()


def test_project_points_broadcast_and_camera_frame():
    c, p, _ = _random_setup(3, 5, seed=4)
    uv_b, _ = project_points(p[:1], c, 64)
    uv_e, _ = project_points(p[:1].expand(3, -1, -1), c, 64)
    assert torch.allclose(uv_b, uv_e)
    pc = to_camera_frame(p, c)
    cam2world = cameras.split_camera_vector(c)[0]
    back = (pc - 0) @ cam2world[:, :3, :3].transpose(1, 2) + cam2world[:, None, :3, 3]
    assert torch.allclose(back, p, atol=1e-6)  # float32-built rotations


def test_project_points_gradcheck():
    c, p, _ = _random_setup(2, 3, seed=5)
    c = c.clone().requires_grad_(True)
    p = p.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda pp, cc: project_points(pp, cc, 64), (p, c))


def test_inside_image_masks_behind_camera_and_outside():
    c = cameras.frontal_camera(1)
    pts = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [2.0, 0.0, 0.0]]])
    uv, z = project_points(pts, c, 64)
    assert inside_image(uv, z, 64).tolist() == [[True, False, False]]


# --------------------------------------------------------------------------------------------
# splat_to_image / sample_image
# --------------------------------------------------------------------------------------------

def test_splat_round_trips_labels_at_pixel_centres():
    s, n = 16, 2
    c, _, _ = _random_setup(n, 1, seed=6)
    g = torch.Generator().manual_seed(0)
    centres = pixel_centers(s, dtype=torch.float64).expand(n, -1, -1)
    pts = _unproject(centres, 2.6, c, s)
    uv, z = project_points(pts, c, s)
    labels = torch.rand(n, s * s, 2, generator=g, dtype=torch.float64)
    keep = torch.rand(n, s * s, generator=g) < 0.6
    img, cov = splat_to_image(uv, labels, keep, s)
    assert img.shape == (n, 2, s, s) and cov.shape == (n, 1, s, s)
    expect = (labels * keep.unsqueeze(-1)).reshape(n, s, s, 2).permute(0, 3, 1, 2)
    assert torch.allclose(img, expect, atol=1e-12)
    assert torch.equal(cov[:, 0].bool(), keep.reshape(n, s, s))
    # and nearest sampling reads the labels back at those points
    back = sample_image(img, uv, mode="nearest")
    assert torch.allclose(back[keep], labels[keep])


def test_splat_averages_collisions_ignores_outside_and_is_differentiable():
    uv = torch.tensor([[[1.2, 0.7], [1.9, 0.1], [5.5, 5.5], [-0.1, 0.5], [0.5, float("nan")]]])
    vals = torch.tensor([[[1.0], [3.0], [7.0], [100.0], [100.0]]], requires_grad=True)
    img, cov = splat_to_image(uv, vals, None, 4)
    assert img[0, 0, 0, 1].item() == pytest.approx(2.0)
    assert cov.sum().item() == 1.0 and cov[0, 0, 0, 1] == 1
    img.sum().backward()
    assert torch.allclose(vals.grad[0, :, 0], torch.tensor([0.5, 0.5, 0.0, 0.0, 0.0]))
    v64 = torch.rand(1, 5, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: splat_to_image(uv.double(), v, None, 4)[0], (v64,))


def test_sample_image_nearest_reads_projected_pixel():
    s, n, m = 24, 3, 200
    c, p, _ = _random_setup(n, m, seed=7)
    uv, z = project_points(p, c, s)
    inside = inside_image(uv, z, s)
    assert inside.float().mean() > 0.5  # the 13° field of view crops the box corners
    assert (~inside).any()
    g = torch.Generator().manual_seed(1)
    img = torch.rand(n, 3, s, s, generator=g, dtype=torch.float64)
    out = sample_image(img, uv, mode="nearest")
    for b in range(n):
        for k in torch.nonzero(inside[b]).squeeze(-1).tolist():
            j, i = int(uv[b, k, 0].floor()), int(uv[b, k, 1].floor())
            assert torch.equal(out[b, k], img[b, :, i, j])
    assert (out[~inside] == 0).all()


def test_sample_image_bilinear_convention():
    g = torch.Generator().manual_seed(2)
    img = torch.rand(2, 3, 8, 10, generator=g, dtype=torch.float64)
    rows, cols = torch.meshgrid(torch.arange(8), torch.arange(10), indexing="ij")
    centres = torch.stack([cols, rows], -1).reshape(1, -1, 2).double().expand(2, -1, -1) + 0.5
    got = sample_image(img, centres, mode="bilinear")
    assert torch.allclose(got, img.reshape(2, 3, -1).transpose(1, 2), atol=1e-12)
    near = sample_image(img, centres, mode="nearest")
    assert torch.allclose(near, got, atol=1e-12)
    # a quarter pixel right of centre (row 2, col 3) mixes 3/4 of col 3 and 1/4 of col 4
    q = torch.tensor([[[3.75, 2.5]]], dtype=torch.float64).expand(2, -1, -1)
    v = sample_image(img, q, mode="bilinear")[:, 0]
    assert torch.allclose(v, 0.75 * img[:, :, 2, 3] + 0.25 * img[:, :, 2, 4], atol=1e-12)
    with pytest.raises(ValueError):
        sample_image(img, q, mode="bicubic")


# --------------------------------------------------------------------------------------------
# Plücker orientation projection
# --------------------------------------------------------------------------------------------

def test_orientation_convention_frontal():
    c = cameras.frontal_camera(1)
    p = torch.zeros(1, 4, 3)
    o = torch.tensor([[[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0]]])
    theta, w = project_orientations(p, o, c)
    # vertical → 0; horizontal → π/2; world right-and-down → image (1, 1) → π/4; right-up → 3π/4
    expect = torch.tensor([0.0, math.pi / 2, math.pi / 4, 3 * math.pi / 4])
    assert orientation_error(theta[0], expect).max() < 1e-5
    assert torch.allclose(w[0], torch.ones(4), atol=1e-6)


def test_plucker_equals_endpoint_projection_on_many_cameras():
    n, m = 1200, 4
    c, p, o = _random_setup(n, m, seed=2024)
    theta, w = project_orientations(p, o, c)
    eps = 1e-4
    uv0, _ = project_points(p, c, 512)
    uv1, z1 = project_points(p + eps * o, c, 512)
    d = uv1 - uv0
    theta_fd = _theta_of(d[..., 0], d[..., 1])
    keep = w > 1e-3
    assert keep.float().mean() > 0.999
    assert (z1 > 0).all()
    err = orientation_error(theta[keep], theta_fd[keep])
    assert err.max().item() < 0.01 * DEG
    assert ((theta >= 0) & (theta < math.pi)).all()
    # the signed 2D direction agrees with the endpoint motion (positive multiple)
    dd, _ = image_line_directions(p, o, c)
    assert ((dd * d).sum(-1)[keep] > 0).all()


def test_plucker_equals_jacobian_form():
    c, p, o = _random_setup(300, 5, seed=11)
    theta, w = project_orientations(p, o, c)
    pc = to_camera_frame(p, c)
    R = cameras.world_to_camera(cameras.split_camera_vector(c)[0])[0]
    oc = o @ R.transpose(1, 2)
    x, y, z = pc.unbind(-1)
    ox, oy, oz = oc.unbind(-1)
    f = cameras.FOCAL
    du = f * (ox * z - x * oz) / z**2
    dv = f * (oy * z - y * oz) / z**2
    keep = w > 1e-3
    assert orientation_error(theta, _theta_of(du, dv))[keep].max().item() < 1e-7
    # weight = sin of the angle between the line and the viewing ray
    cosg = (pc * oc).sum(-1).abs() / (pc.norm(dim=-1) * oc.norm(dim=-1))
    assert torch.allclose(w, torch.sqrt(1 - cosg**2), atol=1e-7)


def test_plucker_invariant_to_sign_and_scale():
    c, p, o = _random_setup(50, 20, seed=12)
    t0, w0 = project_orientations(p, o, c)
    for s in (-1.0, 3.7, -0.01, 250.0):
        t1, w1 = project_orientations(p, s * o, c)
        assert orientation_error(t0, t1).max().item() < 1e-9
        assert torch.allclose(w0, w1, atol=1e-12)
    v0, _ = project_orientations_doubled(p, o, c)
    v1, _ = project_orientations_doubled(p, -5 * o, c)
    assert torch.allclose(v0, v1, atol=1e-10)


def test_doubled_output_matches_theta_and_is_unit():
    c, p, o = _random_setup(100, 10, seed=13, dtype=torch.float32)
    theta, w = project_orientations(p, o, c)
    v, w2 = project_orientations_doubled(p, o, c)
    assert theta.dtype == torch.float32 and v.shape == (100, 10, 2)
    assert torch.equal(w, w2)
    assert torch.allclose(v.norm(dim=-1), torch.ones_like(w), atol=1e-5)
    keep = w > 1e-2
    assert torch.allclose(v[keep], angles_to_doubled(theta)[keep], atol=1e-4)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_degenerate_line_through_camera_centre(dtype):
    c, p, _ = _random_setup(3, 4, seed=14, dtype=dtype)
    centre = cameras.camera_centers(c)[:, None, :]
    o = (p - centre)  # the strand points straight at the camera
    p = p.clone().requires_grad_(True)
    o = o.clone().requires_grad_(True)
    theta, w = project_orientations(p, o, c)
    v, _ = project_orientations_doubled(p, o, c)
    assert (w < 1e-6).all()
    assert torch.isfinite(theta).all() and torch.isfinite(v).all()
    assert ((theta >= 0) & (theta < math.pi)).all()
    (theta.sum() + w.sum() + v.sum()).backward()
    assert torch.isfinite(p.grad).all() and torch.isfinite(o.grad).all()
    # θ is guarded: constant (zero gradient) on degenerate lines instead of ~1/|d| blow-ups
    p.grad = o.grad = None
    project_orientations(p, o, c)[0].sum().backward()
    assert (p.grad == 0).all() and (o.grad == 0).all()
    # the weighted loss stays well-behaved too
    p.grad = o.grad = None
    theta, w = project_orientations(p, o, c)
    (w * orientation_error(theta, 0.3)).sum().backward()
    assert torch.isfinite(p.grad).all() and torch.isfinite(o.grad).all()


def test_degenerate_exact_zero_moment_frontal():
    # on the optical axis of the frontal camera, pointing along it: m_c is exactly 0
    m = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
    m[2, 3] = cameras.RADIUS
    c = cameras.camera_vector(m[None])  # exact frontal camera
    p = torch.tensor([[[0.0, 0.0, 0.1]]], dtype=torch.float64, requires_grad=True)
    o = torch.tensor([[[0.0, 0.0, 1.0]]], dtype=torch.float64, requires_grad=True)
    theta, w = project_orientations(p, o, c)
    v, _ = project_orientations_doubled(p, o, c)
    assert w.item() == 0.0 and theta.item() == 0.0
    assert torch.equal(v, torch.tensor([[[1.0, 0.0]]], dtype=torch.float64))
    (theta + w + v.sum()).sum().backward()
    assert torch.isfinite(p.grad).all() and torch.isfinite(o.grad).all()


def test_zero_direction_is_finite():
    c, p, _ = _random_setup(2, 3, seed=15)
    o = torch.zeros_like(p, requires_grad=True)
    theta, w = project_orientations(p, o, c)
    theta.sum().backward()
    assert (w == 0).all() and torch.isfinite(theta).all() and torch.isfinite(o.grad).all()


def test_plucker_gradcheck():
    c, p, o = _random_setup(2, 3, seed=21)
    p = p.clone().requires_grad_(True)
    o = o.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda pp, oo: project_orientations_doubled(pp, oo, c), (p, o))
    theta, _ = project_orientations(p, o, c)
    assert (theta > 0.05).all() and (theta < math.pi - 0.05).all()  # away from the wrap
    assert torch.autograd.gradcheck(lambda pp, oo: project_orientations(pp, oo, c)[0], (p, o))
    cc = c.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda pp, oo, ccc: image_line_directions(pp, oo, ccc), (p, o, cc))


# --------------------------------------------------------------------------------------------
# orientation_error
# --------------------------------------------------------------------------------------------

angles = st.floats(-20.0, 20.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(a=angles, b=angles, k=st.integers(-3, 3))
def test_orientation_error_properties(a, b, k):
    ta, tb = torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64)
    e = orientation_error(ta, tb)
    assert 0.0 <= e.item() <= math.pi / 2
    assert abs(e.item() - orientation_error(tb, ta).item()) < 1e-9
    assert abs(e.item() - orientation_error(ta + k * math.pi, tb).item()) < 1e-9
    assert abs(e.item() - orientation_error(ta, tb - k * math.pi).item()) < 1e-9
    # equals the min-form on reduced angles
    ra, rb = a % math.pi, b % math.pi
    d = ra - rb
    assert abs(e.item() - min(abs(d), abs(d - math.pi), abs(d + math.pi))) < 1e-9
    # 0 iff same line: compare the doubled-angle vectors
    same = math.dist((math.cos(2 * a), math.sin(2 * a)), (math.cos(2 * b), math.sin(2 * b))) < 1e-12
    if same:
        assert e.item() < 1e-9
    else:
        assert e.item() > 0


def test_orientation_error_examples():
    assert orientation_error(179 * DEG, 1 * DEG).item() == pytest.approx(2 * DEG, abs=1e-6)
    assert orientation_error(0.0, math.pi / 2).item() == pytest.approx(math.pi / 2)
    assert orientation_error(0.3, 0.3 + math.pi).item() == pytest.approx(0.0, abs=1e-12)
    t = torch.tensor([0.1, 3.0])
    assert orientation_error(t, 0.2).shape == (2,)


# --------------------------------------------------------------------------------------------
# doubled angles and resampling
# --------------------------------------------------------------------------------------------

def test_doubled_round_trip():
    theta = torch.linspace(0, math.pi, 50, dtype=torch.float64)[:-1]
    back = doubled_to_angles(angles_to_doubled(theta))
    assert torch.allclose(back, theta, atol=1e-12)
    v = angles_to_doubled(theta.reshape(7, 7), dim=0)
    assert v.shape == (2, 7, 7)
    assert doubled_to_angles(torch.zeros(3, 2)).eq(0).all()


@pytest.mark.parametrize("mode", ["area", "bilinear"])
def test_resample_wrap_mix_gives_zero_not_ninety(mode):
    # checkerboard of 179° and 1°: the mean line is vertical (0°), a raw-angle mean would give 90°
    i, j = torch.meshgrid(torch.arange(16), torch.arange(16), indexing="ij")
    theta = torch.full((1, 16, 16), 1 * DEG, dtype=torch.float64)
    theta[0][(i + j) % 2 == 0] = 179 * DEG
    out, strength = resample_orientation(theta, 8, mode=mode)
    assert out.shape == (1, 8, 8) and strength.shape == (1, 8, 8)
    # (bilinear's antialiasing weights are not 50/50 at the image border: ~0.02° there)
    assert orientation_error(out, 0.0).max().item() < 0.05 * DEG
    assert ((out >= 0) & (out < math.pi)).all()
    assert torch.allclose(strength, torch.full_like(strength, math.cos(2 * DEG)), atol=1e-3)
    naive = torch.nn.functional.adaptive_avg_pool2d(theta[None], 8)[0]  # what raw angles give
    assert orientation_error(naive, math.pi / 2).max().item() < 1e-9


@pytest.mark.parametrize("value", [0.0, 0.3, math.pi / 2, 3.1])
def test_resample_constant_field(value):
    theta = torch.full((2, 12, 12), value, dtype=torch.float64)
    for size, mode in ((4, "area"), (5, "area"), (24, "bilinear"), (6, "bilinear")):
        out, strength = resample_orientation(theta, size, mode=mode)
        assert orientation_error(out, value).max().item() < 1e-9
        assert torch.allclose(strength, torch.ones_like(strength))


def test_resample_weights_ignore_zero_weight_pixels():
    theta = torch.zeros(1, 8, 8, dtype=torch.float64)
    theta[:, :, ::2] = math.pi / 2  # every other column horizontal ...
    w = torch.ones_like(theta)
    w[:, :, ::2] = 0.0              # ... but with zero confidence
    out, strength = resample_orientation(theta, 2, weight=w)
    assert orientation_error(out, 0.0).max().item() < 1e-9
    assert torch.allclose(strength, torch.full_like(strength, 0.5))  # mean weight × coherence
    out0, s0 = resample_orientation(theta, 2, weight=torch.zeros_like(theta))
    assert (s0 == 0).all() and torch.isfinite(out0).all()
    raw, coh = resample_orientation(theta, 2)
    assert torch.allclose(coh, torch.zeros_like(coh), atol=1e-12)  # 0° and 90° cancel


# --------------------------------------------------------------------------------------------
# visualisation
# --------------------------------------------------------------------------------------------

def test_angle_to_rgb_periodic_and_range():
    theta = torch.rand(4, 9, 9) * math.pi
    rgb = angle_to_rgb(theta)
    assert rgb.shape == (4, 9, 9, 3)
    assert rgb.min() >= 0 and rgb.max() <= 1
    assert torch.allclose(rgb, angle_to_rgb(theta + math.pi), atol=1e-5)
    assert torch.allclose(angle_to_rgb(torch.tensor(0.0)), torch.tensor([1.0, 0.0, 0.0]))
    assert torch.allclose(angle_to_rgb(torch.tensor(math.pi / 2)), torch.tensor([0.0, 1.0, 1.0]),
                          atol=1e-6)
    dim = angle_to_rgb(theta, weight=torch.full_like(theta, 0.5))
    assert torch.allclose(dim, 0.5 * rgb)
    u8 = (rgb * 255).round().to(torch.uint8)
    assert u8.dtype == torch.uint8


def test_orientation_legend():
    s = 64
    leg = orientation_legend(s)
    assert leg.shape == (s, s, 3) and leg.min() >= 0 and leg.max() <= 1
    mid = s // 2
    # straight below the centre is the vertical line (θ = 0), right of it the horizontal one
    assert torch.allclose(leg[s - 4, mid], angle_to_rgb(torch.tensor(0.0)), atol=0.05)
    assert torch.allclose(leg[mid, s - 4], angle_to_rgb(torch.tensor(math.pi / 2)), atol=0.05)
    assert torch.allclose(leg[4, mid], leg[s - 4, mid], atol=0.05)  # opposite side, same line
    assert torch.equal(leg[mid, mid], torch.ones(3))  # centre: background
