"""The lift of image orientations onto the hair surface: plane constraints and their solve."""

import math

import pytest
import torch
import torch.nn.functional as F

from panohair.extract.orientation_lift import lift_cameras, lift_orientations, view_plane_normals
from panohair.geometry.cameras import camera_centers
from panohair.geometry.projection import project_orientations, project_points


def _sphere_points(n: int, radius: float = 0.2, seed: int = 0):
    """Points (n, 3) on a sphere at the origin, their normals and random tangent orientations."""
    g = torch.Generator().manual_seed(seed)
    normal = F.normalize(torch.randn(n, 3, generator=g), dim=-1)
    o = torch.randn(n, 3, generator=g)
    o = F.normalize(o - (o * normal).sum(-1, keepdim=True) * normal, dim=-1)
    return radius * normal, normal, o


def test_the_view_plane_holds_every_line_that_projects_along_the_angle():
    cams = lift_cameras(5)
    p, _, o = _sphere_points(200)
    for j in range(len(cams)):
        theta, weight = project_orientations(p[None], o[None], cams[j: j + 1])
        m = view_plane_normals(p, cams[j: j + 1], theta[0])
        ok = weight[0] > 0.2
        assert ok.sum() > 100
        assert (m[ok] * o[ok]).sum(-1).abs().max() < 1e-4
        # and it is not a plane every direction lies in: the viewing ray is in it, the normal is not
        ray = F.normalize(p - camera_centers(cams[j: j + 1])[0], dim=-1)
        assert (m * ray).sum(-1).abs().max() < 1e-5


def _images(points, orient, cams, s: int = 256):
    """Per view the exact angle, confidence 1, hair mask 1 and ray depth at each point's pixel
    (elsewhere no hair): what a perfect teacher render and Gabor map would give there."""
    v = len(cams)
    theta = torch.zeros(v, s, s)
    conf = torch.zeros(v, s, s)
    hair = torch.zeros(v, 1, s, s)
    depth = torch.full((v, 1, s, s), 1e3)
    for j in range(v):
        c = cams[j: j + 1]
        uv, _ = project_points(points[None], c, s)
        th, _ = project_orientations(points[None], orient[None], c)
        dist = (points - camera_centers(c)[0]).norm(dim=-1)
        col, row = uv[0, :, 0].floor().long(), uv[0, :, 1].floor().long()
        facing = ((camera_centers(c)[0] - points) * points).sum(-1) > 0  # the near side of the sphere
        # the nearest point wins its pixel, as a depth map would keep it
        for i in torch.argsort(dist, descending=True).tolist():
            if facing[i]:
                theta[j, row[i], col[i]] = th[0, i]
                conf[j, row[i], col[i]] = 1.0
                hair[j, 0, row[i], col[i]] = 1.0
                depth[j, 0, row[i], col[i]] = dist[i]
    return theta, conf, hair, depth


def _angle(a, b):
    return torch.rad2deg(torch.acos(F.cosine_similarity(a, b, dim=-1).abs().clamp(max=1.0)))


def test_exact_views_give_back_the_exact_orientations_and_unseen_points_keep_the_students():
    p, n, o = _sphere_points(120)
    cams = lift_cameras(6)
    theta, conf, hair, depth = _images(p, o, cams)
    student = F.normalize(o + 0.8 * torch.randn(o.shape, generator=torch.Generator().manual_seed(1)), dim=-1)
    exact, weight = lift_orientations(p, n, student, cams, theta, conf, hair, depth, prior_weight=0.0)
    seen = weight > 0
    assert seen.float().mean() > 0.8
    assert _angle(student, o)[seen].mean() > 20.0
    # one view and the tangent plane fix the direction: without the prior the lift is exact
    assert _angle(exact, o)[seen].max() < 0.05
    assert torch.allclose(exact[~seen], student[~seen], atol=1e-6)
    # the prior (for noisy maps) tips it toward the student's, the more where the views are few or
    # grazing, but leaves it far nearer the truth
    lifted, _ = lift_orientations(p, n, student, cams, theta, conf, hair, depth)
    assert _angle(lifted, o)[seen].mean() < 0.3 * _angle(student, o)[seen].mean()
    lifted = exact
    assert torch.allclose(lifted.norm(dim=-1), torch.ones(len(p)), atol=1e-5)


def test_a_point_behind_the_surface_the_depth_map_shows_is_not_lifted():
    p, n, o = _sphere_points(60)
    cams = lift_cameras(3)
    theta, conf, hair, depth = _images(p, o, cams)
    student = F.normalize(o + torch.tensor([0.3, -0.2, 0.1]), dim=-1)
    lifted, weight = lift_orientations(p, n, student, cams, theta, conf, hair, depth - 0.01)
    assert (weight == 0).all() and torch.allclose(lifted, student, atol=1e-6)


def test_low_confidence_and_non_hair_pixels_do_not_count():
    p, n, o = _sphere_points(60)
    cams = lift_cameras(3)
    theta, conf, hair, depth = _images(p, o, cams)
    student = F.normalize(o + torch.tensor([0.3, -0.2, 0.1]), dim=-1)
    _, w_low = lift_orientations(p, n, student, cams, theta, 0.2 * conf, hair, depth)
    _, w_skin = lift_orientations(p, n, student, cams, theta, conf, 0 * hair, depth)
    assert (w_low == 0).all() and (w_skin == 0).all()


def test_lift_cameras_ring_the_head_and_need_a_view():
    cams = lift_cameras(9)
    centres = camera_centers(cams)
    assert cams.shape == (9, 25)
    yaw = torch.atan2(centres[:, 0], centres[:, 2])
    assert len(torch.unique((torch.rad2deg(yaw) / 10).round())) == 9  # no two views at the same yaw
    assert (centres[:, 1] > 0).all()  # every view from a little above or higher: the crown is hair
    assert centres[6:, 1].min() > centres[:6, 1].max()
    with pytest.raises(ValueError, match="at least one view"):
        lift_cameras(0)
    with pytest.raises(ValueError, match="normals must have shape"):
        lift_orientations(torch.zeros(4, 3), torch.zeros(3, 3), torch.zeros(4, 3), cams[:1],
                          torch.zeros(1, 8, 8), torch.zeros(1, 8, 8), torch.zeros(1, 1, 8, 8),
                          torch.zeros(1, 1, 8, 8))
    assert math.isclose(float(centres.norm(dim=-1).std()), 0.0, abs_tol=1e-5)  # all at the same radius
