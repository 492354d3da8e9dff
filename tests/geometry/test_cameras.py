import math

import pytest
import torch

from panohair.geometry import cameras as cam


def test_frontal_camera_sits_on_z_axis_looking_at_origin():
    c = cam.frontal_camera()
    c2w, K = cam.split_camera_vector(c)
    torch.testing.assert_close(c2w[0, :3, 3], torch.tensor([0.0, 0.0, 2.7]), atol=1e-6, rtol=0)
    torch.testing.assert_close(c2w[0, :3, :3], torch.diag(torch.tensor([1.0, -1.0, -1.0])), atol=1e-6, rtol=0)
    torch.testing.assert_close(K[0], torch.tensor([[4.2647, 0, 0.5], [0, 4.2647, 0.5], [0, 0, 1.0]]))
    # Translation entries of the 25-vector are c[3], c[7], c[11].
    assert c[0, 11].item() == pytest.approx(2.7)


def test_camera_vector_round_trips():
    g = torch.Generator().manual_seed(3)
    c = cam.sample_poses(64, g)
    c2w, K = cam.split_camera_vector(c)
    torch.testing.assert_close(cam.camera_vector(c2w, K), c)
    with pytest.raises(ValueError):
        cam.split_camera_vector(torch.zeros(2, 24))


def test_poses_are_rigid_opencv_frames_looking_at_origin():
    g = torch.Generator().manual_seed(0)
    c2w, _ = cam.split_camera_vector(cam.sample_poses(256, g))
    R, o = c2w[:, :3, :3], c2w[:, :3, 3]
    torch.testing.assert_close(R.transpose(1, 2) @ R, torch.eye(3).expand(256, 3, 3), atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(256), atol=1e-5, rtol=0)
    torch.testing.assert_close(o.norm(dim=-1), torch.full((256,), 2.7), atol=1e-5, rtol=0)
    forward = R[:, :, 2]
    torch.testing.assert_close(forward, -o / 2.7, atol=1e-5, rtol=0)
    # Image "down" (camera +y) points toward world -y for every upright camera.
    assert (R[:, 1, 1] < 0).all()


def test_lookat_sampler_phi_remapping_and_yaw_sign():
    # h = v = π/2 is frontal; yaw > 0 moves toward +x; pitch < 0 puts the camera above.
    o = cam.yaw_pitch_pose(torch.tensor([0.5]), torch.tensor([0.0]))[0, :3, 3]
    assert o[0] > 0
    o = cam.yaw_pitch_pose(torch.tensor([0.0]), torch.tensor([-0.2]))[0, :3, 3]
    assert o[1] > 0
    # φ = arccos(1 - 2v/π): a pitch offset p near the equator lifts the camera by about 2p/π rad.
    elevation = math.asin(o[1].item() / 2.7)
    assert elevation == pytest.approx(math.asin(2 * 0.2 / math.pi), rel=1e-5)
    # Back view: yaw π sits at -z.
    o = cam.yaw_pitch_pose(torch.tensor([math.pi]), torch.tensor([0.0]))[0, :3, 3]
    torch.testing.assert_close(o, torch.tensor([0.0, 0.0, -2.7]), atol=1e-5, rtol=0)


def test_lookat_point_offsets_forward_but_not_origin():
    look = torch.tensor([0.0, 0.0, 0.2])
    c2w = cam.lookat_pose(math.pi / 2, math.pi / 2, lookat=look)
    torch.testing.assert_close(c2w[0, :3, 3], torch.tensor([0.0, 0.0, 2.7]), atol=1e-6, rtol=0)
    torch.testing.assert_close(c2w[0, :3, 2], torch.tensor([0.0, 0.0, -1.0]), atol=1e-6, rtol=0)


def test_overlap_is_one_for_the_same_view_and_falls_with_yaw():
    c0 = cam.frontal_camera()
    yaws = torch.tensor([0.0, 0.5, 1.0, 1.5, math.pi])
    ov = cam.view_overlap(c0, cam.camera_vector(cam.yaw_pitch_pose(yaws, torch.zeros(5))))
    assert ov[0].item() == pytest.approx(1.0)
    assert (ov[1:] < ov[:-1]).all()
    assert ov[-1].item() < 0.05  # the back view sees almost none of the face side


def test_overlap_on_a_sphere_matches_closed_form():
    # Sphere of radius r seen from distance d: visible cap is n·ĉ > r/d; a front-facing test in a
    # second camera at yaw Δ keeps the part of the cap with n·ĉ_i > r/d. The pixel-weighted share is
    # checked against a Monte-Carlo estimate using the same pixel rays, computed independently.
    r = 0.2
    c0 = cam.frontal_camera()
    c1 = cam.camera_vector(cam.yaw_pitch_pose(torch.tensor([0.8]), torch.tensor([0.0])))
    p, n, _ = cam.proxy_surface_points(c0, 96, axes=(r, r, r))
    torch.testing.assert_close(p.norm(dim=-1), torch.full((len(p),), r), atol=1e-5, rtol=0)
    centre1 = cam.camera_centers(c1)[0]
    expect = (((centre1 - p) * n).sum(-1) > 0).float().mean()
    got = cam.view_overlap(c0, c1, 96, axes=(r, r, r))[0]
    assert got.item() == pytest.approx(expect.item(), abs=1e-6)
    assert 0.5 < got.item() < 1.0


@pytest.mark.parametrize("seed", range(8))
def test_every_sampled_overlapping_view_meets_the_bound(seed):
    g = torch.Generator().manual_seed(seed)
    views = cam.sample_overlapping_views(3, g, min_overlap=0.7)
    assert views.shape == (3, 25)
    ov = cam.view_overlap(views[:1], views)
    assert (ov > 0.7).all(), ov
    # The views are genuinely different, so the multi-view loss sees more than one direction.
    c2w, _ = cam.split_camera_vector(views)
    assert (c2w[1:, :3, 3] - c2w[:1, :3, 3]).norm(dim=-1).max() > 0.05


def test_sampling_is_deterministic_under_a_seed():
    a = cam.sample_overlapping_views(3, torch.Generator().manual_seed(5))
    b = cam.sample_overlapping_views(3, torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_orbit_spreads_yaw_over_the_full_circle():
    c2w, _ = cam.split_camera_vector(cam.orbit_poses(4))
    o = c2w[:, :3, 3]
    torch.testing.assert_close(o[2], torch.tensor([0.0, 0.0, -2.7]), atol=1e-5, rtol=0)
    torch.testing.assert_close(o.sum(0), torch.zeros(3), atol=1e-5, rtol=0)
