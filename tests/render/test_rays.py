import math

import pytest
import torch

from panohair.geometry.cameras import (
    camera_vector,
    frontal_camera,
    split_camera_vector,
    yaw_pitch_pose,
)
from panohair.render.rays import RayBundle, camera_rays, pixel_uv, random_pixels


def _cameras():
    yaw = torch.tensor([0.0, 1.0, -2.5])
    pitch = torch.tensor([0.0, -0.2, 0.25])
    return camera_vector(yaw_pitch_pose(yaw, pitch))


def _project(c, points):
    """Pixel (u, v) in normalised image coordinates of world points (N, P, 3)."""
    cam2world, K = split_camera_vector(c)
    w2c = torch.linalg.inv(cam2world)  # exact inverse, also for float32 rotations cast to float64
    pc = torch.einsum("nij,npj->npi", w2c[:, :3, :3], points) + w2c[:, None, :3, 3]
    uvw = torch.einsum("nij,npj->npi", K, pc)
    return uvw[..., :2] / uvw[..., 2:], pc[..., 2]


def test_shapes_units_origins():
    c = _cameras()
    o, d = camera_rays(c, 16)
    assert o.shape == d.shape == (3, 256, 3)
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(3, 256))
    torch.testing.assert_close(o, c[:, :16].reshape(3, 4, 4)[:, None, :3, 3].expand(3, 256, 3))


def test_frontal_orientation_and_pixel_order():
    R = 8
    o, d = camera_rays(frontal_camera(), R)
    d = d.reshape(R, R, 3)
    # Frontal camera at +z looks toward −z.
    assert (d[..., 2] < 0).all()
    # Row-major: column j grows toward world +x, row i grows downward (world −y).
    assert (d[:, 1:, 0] > d[:, :-1, 0]).all()
    assert (d[1:, :, 1] < d[:-1, :, 1]).all()
    assert d[0, 0, 0] < 0 and d[0, 0, 1] > 0  # top-left pixel looks left and up
    # Even R: the four centre pixels are symmetric around the optical axis.
    half = 0.5 / R / 4.2647
    expected = torch.nn.functional.normalize(torch.tensor([half, -half, -1.0]), dim=0)
    torch.testing.assert_close(d[R // 2, R // 2], expected)


def test_pixel_uv():
    u, v = pixel_uv(torch.tensor([0, 1, 4, 15]), 4)
    torch.testing.assert_close(u, torch.tensor([0.125, 0.375, 0.125, 0.875]))
    torch.testing.assert_close(v, torch.tensor([0.125, 0.125, 0.375, 0.875]))


def test_projection_roundtrip_pixel_centres():
    c = _cameras()
    R = 12
    o, d = camera_rays(c, R)
    pts = o + 2.7 * d
    uv, z = _project(c, pts)
    assert (z > 0).all()
    r = (torch.arange(R, dtype=torch.float32) + 0.5) / R
    vv, uu = torch.meshgrid(r, r, indexing="ij")
    expected = torch.stack([uu, vv], -1).reshape(1, R * R, 2).expand(3, -1, -1)
    torch.testing.assert_close(uv, expected, atol=1e-5, rtol=0)


def test_skew_term_is_inverse_of_K():
    c = _cameras().double()
    K = c[:, 16:].reshape(-1, 3, 3).clone()
    K[:, 0, 1] = 0.3  # skew
    K[:, 0, 2] = 0.45
    K[:, 1, 2] = 0.55
    K[:, 1, 1] = 4.0
    c = torch.cat([c[:, :16], K.reshape(-1, 9)], -1)
    o, d = camera_rays(c, 10)
    assert d.dtype == torch.float64
    uv, _ = _project(c, o + d)
    r = (torch.arange(10, dtype=torch.float64) + 0.5) / 10
    vv, uu = torch.meshgrid(r, r, indexing="ij")
    expected = torch.stack([uu, vv], -1).reshape(1, 100, 2).expand(3, -1, -1)
    torch.testing.assert_close(uv, expected)


def test_pixel_subset_matches_full_grid():
    c = _cameras()
    g = torch.Generator().manual_seed(3)
    pix = random_pixels(3, 20, 50, g)
    assert pix.shape == (3, 50) and pix.dtype == torch.int64
    assert all(len(set(p.tolist())) == 50 for p in pix)
    assert int(pix.min()) >= 0 and int(pix.max()) < 400
    o, d = camera_rays(c, 20)
    os_, ds = camera_rays(c, 20, pix)
    idx = pix[..., None].expand(-1, -1, 3)
    torch.testing.assert_close(ds, d.gather(1, idx))
    torch.testing.assert_close(os_, o.gather(1, idx))
    assert torch.equal(random_pixels(3, 20, 50, torch.Generator().manual_seed(3)), pix)


def test_bad_inputs():
    with pytest.raises(ValueError):
        camera_rays(torch.zeros(2, 16), 4)
    with pytest.raises(ValueError):
        camera_rays(frontal_camera(), 4, torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ValueError):
        camera_rays(frontal_camera(), 4, torch.zeros(1, 3))
    with pytest.raises(ValueError):
        random_pixels(1, 4, 17)


def test_ray_bundle():
    c = frontal_camera(2)
    rb = RayBundle.from_cameras(c, 4)
    assert rb.points(torch.full((2, 16, 5), 2.7)).shape == (2, 16, 5, 3)
    # The central rays reach near the origin at t = 2.7.
    p = rb.points(torch.full((2, 16, 1), 2.7))[:, :, 0]
    assert p.norm(dim=-1).max() < 2.7 * math.tan(0.5 / 4.2647) * math.sqrt(2) + 1e-4
    img = rb.to_image(torch.arange(32.0).reshape(2, 16, 1))
    assert img.shape == (2, 4, 4, 1) and img[0, 1, 2, 0] == 6
    sub = RayBundle.from_cameras(c, 4, torch.tensor([[0, 5], [1, 2]]))
    with pytest.raises(ValueError):
        sub.to_image(torch.zeros(2, 2))
