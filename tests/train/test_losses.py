import itertools
import math

import pytest
import torch
import torch.nn.functional as F

from panohair.geometry.cameras import camera_centers, sample_overlapping_views
from panohair.geometry.projection import project_orientations, project_points
from panohair.render.rays import camera_rays
from panohair.train.losses import (
    LossWeights,
    density_l1,
    density_schedule,
    eikonal_loss,
    hair_bce,
    image_mse,
    normal_loss,
    occupancy_bce,
    projection_loss,
    tangential_loss,
    total_loss,
    weighted_terms,
)

RADIUS = 0.2  # the scene: points on a sphere of this radius at the origin


def _rotate(v: torch.Tensor, axis: torch.Tensor, angle: float) -> torch.Tensor:
    """Rodrigues rotation of v (M, 3) about unit axes (M, 3)."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + torch.linalg.cross(axis, v, dim=-1) * s + axis * (axis * v).sum(-1, keepdim=True) * (1 - c)


def _scene(seed=0, m=400, k=3, s=256, dtype=torch.float32):
    """Surface points of a sphere seen by view 0, tangent orientations, k overlapping views and
    exact target maps: each view's projected true angle written at each point's pixel.

    Returns dict with points (M, 3), normals (M, 3), orient (M, 3), cams (K, 25), theta (K, M)
    true projected angles, pix (K, M) flat pixel indices, gabor_theta / gabor_weight /
    depth (K, S, S) (depth = the point distances written at their pixels, +inf elsewhere)."""
    g = torch.Generator().manual_seed(seed)
    cams = sample_overlapping_views(k, g).to(dtype)
    n = F.normalize(torch.randn(8 * m, 3, generator=g, dtype=dtype), dim=-1)
    c0 = camera_centers(cams[:1])[0]
    n = n[((c0 - RADIUS * n) * n).sum(-1) > 0.05][:m]  # facing view 0 (visible on a sphere)
    p = RADIUS * n
    r = torch.randn(n.shape, generator=g, dtype=dtype)
    o = F.normalize(r - (r * n).sum(-1, keepdim=True) * n, dim=-1)  # tangent
    kk, mm = cams.shape[0], p.shape[0]
    uv, z = project_points(p.expand(kk, mm, 3), cams, s)
    assert (z > 0).all() and (uv >= 0).all() and (uv < s).all()
    pix = uv[..., 1].floor().long() * s + uv[..., 0].floor().long()
    # Keep points that own their pixel in every view (no two targets written to one pixel).
    keep = torch.ones(mm, dtype=torch.bool)
    for i in range(kk):
        _, inv, counts = torch.unique(pix[i], return_inverse=True, return_counts=True)
        keep &= counts[inv] == 1
    p, n, o, pix = p[keep], n[keep], o[keep], pix[:, keep]
    mm = p.shape[0]
    theta, _ = project_orientations(p.expand(kk, mm, 3), o.expand(kk, mm, 3), cams)
    dist = (p[None] - camera_centers(cams)[:, None]).norm(dim=-1)
    gabor_theta = torch.zeros(kk, s * s, dtype=dtype)
    gabor_weight = torch.zeros(kk, s * s, dtype=dtype)
    depth = torch.full((kk, s * s), float("inf"), dtype=dtype)
    for i in range(kk):
        gabor_theta[i, pix[i]] = theta[i]
        gabor_weight[i, pix[i]] = 1.0
        depth[i, pix[i]] = dist[i]
    return {"points": p, "normals": n, "orient": o, "cams": cams, "theta": theta, "pix": pix, "dist": dist,
                "gabor_theta": gabor_theta.reshape(kk, s, s), "gabor_weight": gabor_weight.reshape(kk, s, s),
                "depth": depth.reshape(kk, s, s)}


def _loss(sc, orient=None, **kw):
    o = sc["orient"] if orient is None else orient
    return projection_loss(sc["points"], o, sc["cams"], sc["gabor_theta"], sc["gabor_weight"], **kw)


def _endpoint_angles(p, o, cams, s, h=1e-5):
    """Independent projected angle: direction from the image of p to the image of p + h·o."""
    k, m = cams.shape[0], p.shape[0]
    uv0, _ = project_points(p.expand(k, m, 3), cams, s)
    uv1, _ = project_points((p + h * o).expand(k, m, 3), cams, s)
    d = uv1 - uv0
    return torch.remainder(torch.atan2(d[..., 0], d[..., 1]), math.pi)


# --------------------------------------------------------------------------------------------
# Projection loss
# --------------------------------------------------------------------------------------------

def test_projection_loss_is_zero_for_exact_and_flipped_orientation():
    sc = _scene()
    m = sc["points"].shape[0]
    assert m > 300
    loss, stats = _loss(sc)
    assert loss.item() < 1e-5
    assert stats["valid"].shape == (3,) and (stats["valid"] >= m - 5).all()  # few grazing lines
    loss_flip, _ = _loss(sc, orient=-sc["orient"])
    assert loss_flip.item() < 1e-5
    loss_scaled, _ = _loss(sc, orient=3.0 * sc["orient"])  # length does not matter either
    assert loss_scaled.item() < 1e-5
    # With the depth maps the points are all visible in their own pixel: still zero.
    loss_d, stats_d = _loss(sc, visible_depth=sc["depth"])
    assert loss_d.item() < 1e-5 and (stats_d["occluded"] == 0).all()


def test_projection_loss_equals_a_constant_target_offset():
    sc = _scene()
    off = 0.3
    sc["gabor_theta"] = torch.remainder(sc["gabor_theta"] + off, math.pi)
    loss, stats = _loss(sc)
    torch.testing.assert_close(stats["error"], torch.full((3,), off), atol=1e-5, rtol=0)
    assert abs(loss.item() - 3 * off) < 3e-5


def test_rotated_orientation_gives_the_analytic_error():
    s = 256
    sc = _scene(seed=1, s=s, dtype=torch.float64)
    o_rot = _rotate(sc["orient"], sc["normals"], 0.6)  # still tangent, 0.6 rad off in 3D
    loss, stats = _loss(sc, orient=o_rot)
    # Independent computation: endpoint projection and the min-form of the error, written out.
    th_hat = _endpoint_angles(sc["points"], o_rot, sc["cams"], s)
    delta = th_hat - sc["theta"]
    err = torch.minimum(torch.minimum(delta.abs(), (delta - math.pi).abs()), (delta + math.pi).abs())
    rays = F.normalize(sc["points"][None] - camera_centers(sc["cams"])[:, None], dim=-1)
    sin_g = torch.linalg.cross(rays, F.normalize(o_rot, dim=-1).expand_as(rays), dim=-1).norm(dim=-1)
    ok = (sin_g >= 0.05).to(err.dtype)
    expect = (err * ok).sum(-1) / ok.sum(-1)
    assert (expect > 0.05).all()
    torch.testing.assert_close(stats["error"], expect, atol=1e-6, rtol=0)
    torch.testing.assert_close(loss, expect.sum(), atol=3e-6, rtol=0)
    torch.testing.assert_close(stats["valid"], ok.sum(-1).long())


def test_occluded_points_are_skipped():
    sc = _scene()
    sc["gabor_theta"][1] = torch.remainder(sc["gabor_theta"][1] + 0.5, math.pi)  # view 1 wrong
    loss, stats = _loss(sc, visible_depth=sc["depth"])
    assert abs(loss.item() - 0.5) < 1e-4  # visible everywhere: view 1's error counts
    depth = sc["depth"].clone()
    depth[1] = depth[1] - 0.05  # something 5 cm in front of every point in view 1
    loss, stats = _loss(sc, visible_depth=depth)
    m = sc["points"].shape[0]
    assert stats["valid"][1] == 0 and stats["occluded"][1] == m
    assert loss.item() < 1e-5
    depth[1] = sc["depth"][1] + 0.005  # a surface *behind* the point (within tolerance): kept
    loss, stats = _loss(sc, visible_depth=depth)
    assert stats["occluded"][1] == 0 and abs(loss.item() - 0.5) < 1e-4


def test_back_facing_points_are_occluded_by_a_real_depth_map():
    s = 256
    sc = _scene(seed=2, s=s)
    cams = sc["cams"]
    # First-hit ray distance of the sphere for every pixel of every view.
    o, d = camera_rays(cams, s)
    b = (o * d).sum(-1)
    disc = b * b - ((o * o).sum(-1) - RADIUS**2)
    t = torch.where(disc > 0, -b - disc.clamp_min(0).sqrt(), torch.full_like(b, float("inf")))
    depth = t.reshape(-1, s, s)
    _, stats = _loss(sc, visible_depth=depth)
    facing = ((camera_centers(cams)[:, None] - sc["points"][None]) * sc["normals"][None]).sum(-1)
    facing = facing / (camera_centers(cams)[:, None] - sc["points"][None]).norm(dim=-1)
    # Recompute the occlusion decision per point through the public function, one view at a time.
    for i in range(cams.shape[0]):
        back, front = facing[i] < -0.3, facing[i] > 0.3
        if back.any():
            sub = {**sc, "points": sc["points"][back], "orient": sc["orient"][back]}
            _, st = _loss(sub, visible_depth=depth)
            assert st["occluded"][i] == back.sum()
        sub = {**sc, "points": sc["points"][front], "orient": sc["orient"][front]}
        _, st = _loss(sub, visible_depth=depth)
        assert st["occluded"][i] == 0
    # (Grazing points of view 0 itself may fail the depth test here: they are random points, not
    # at pixel centres, and the sphere's depth varies by more than the tolerance within a pixel.)
    assert stats["occluded"][1:].sum() > 0  # the scene does exercise occlusion


def test_single_view_uses_only_view_zero():
    sc = _scene()
    for i in (1, 2):
        sc["gabor_theta"][i] = torch.remainder(sc["gabor_theta"][i] + 0.4, math.pi)
    single, stats = _loss(sc, single_view=True)
    assert single.item() < 1e-5 and stats["valid"].shape == (1,)
    multi, _ = _loss(sc)
    assert abs(multi.item() - 0.8) < 1e-4


def test_zero_weight_pixels_and_grazing_lines_are_skipped():
    sc = _scene()
    m = sc["points"].shape[0]
    _, base = _loss(sc)
    w = sc["gabor_weight"].clone().reshape(3, -1)
    w[0, sc["pix"][0, :10]] = 0.0
    sc2 = {**sc, "gabor_weight": w.reshape_as(sc["gabor_weight"])}
    _, st = _loss(sc2)
    assert st["valid"][0] == base["valid"][0] - 10
    # Orientation along view 0's viewing ray: projects to a point, skipped in view 0 only.
    o = sc["orient"].clone()
    c0 = camera_centers(sc["cams"][:1])[0]
    o[0] = F.normalize(sc["points"][0] - c0, dim=0)
    _, st = _loss(sc, orient=o)
    assert st["valid"][0] == base["valid"][0] - 1
    assert torch.isfinite(st["error"]).all()
    assert base["valid"][0] <= m


def test_projection_loss_gradients_are_finite_and_match_finite_differences():
    sc = _scene(seed=3, m=60, dtype=torch.float64)
    o_rot = _rotate(sc["orient"], sc["normals"], 0.5).requires_grad_(True)
    p = sc["points"].clone().requires_grad_(True)
    loss, _ = projection_loss(p, o_rot, sc["cams"], sc["gabor_theta"], sc["gabor_weight"])
    loss.backward()
    for g in (o_rot.grad, p.grad):
        assert torch.isfinite(g).all() and g.abs().sum() > 0
    fn = lambda o: projection_loss(sc["points"], o, sc["cams"], sc["gabor_theta"], sc["gabor_weight"])[0]
    assert torch.autograd.gradcheck(fn, (o_rot.detach().clone().requires_grad_(True),), eps=1e-7, atol=1e-5)


# --------------------------------------------------------------------------------------------
# Other terms
# --------------------------------------------------------------------------------------------

def test_tangential_loss_zero_for_tangent_one_for_normal():
    g = torch.Generator().manual_seed(0)
    n = F.normalize(torch.randn(200, 3, generator=g), dim=-1)
    r = torch.randn(200, 3, generator=g)
    t = F.normalize(r - (r * n).sum(-1, keepdim=True) * n, dim=-1)
    assert tangential_loss(t, 5.0 * n).item() < 1e-6  # unnormalised gradient is fine
    assert abs(tangential_loss(n, 0.3 * n).item() - 1.0) < 1e-6
    assert abs(tangential_loss(-n, n).item() - 1.0) < 1e-6  # sign-free
    mixed = torch.cat([t[:100], n[100:]])
    w = torch.cat([torch.ones(100), torch.zeros(100)])
    assert tangential_loss(mixed, n, w).item() < 1e-6
    assert abs(tangential_loss(mixed, n).item() - 0.5) < 1e-6


def test_eikonal_zero_for_true_sdf_gradient():
    g = torch.Generator().manual_seed(0)
    x = (torch.rand(500, 3, generator=g) - 0.5).requires_grad_(True)
    c = torch.tensor([0.1, -0.05, 0.0])
    s = (x - c).norm(dim=-1) - 0.24
    (grad,) = torch.autograd.grad(s.sum(), x, create_graph=True)
    assert eikonal_loss(grad).item() < 1e-10
    (grad2,) = torch.autograd.grad((2 * s).sum(), x, create_graph=True)
    assert abs(eikonal_loss(grad2).item() - 1.0) < 1e-5
    eikonal_loss(grad2).backward()
    assert torch.isfinite(x.grad).all()
    z = torch.zeros(4, 3, requires_grad=True)  # a vanishing gradient: finite loss and gradient
    eikonal_loss(z).backward()
    assert torch.isfinite(z.grad).all()


def test_normal_loss_is_zero_when_aligned_and_signed():
    g = torch.Generator().manual_seed(0)
    n = F.normalize(torch.randn(300, 3, generator=g), dim=-1)
    assert normal_loss(4.0 * n, n).item() < 1e-6  # any gradient length
    assert abs(normal_loss(-n, n).item() - 2.0) < 1e-6  # inward: the worst case, not sign-free
    r = torch.randn(300, 3, generator=g)
    t = r - (r * n).sum(-1, keepdim=True) * n
    assert abs(normal_loss(t, n).item() - 1.0) < 1e-5
    angle = 0.3
    tilted = _rotate(n, F.normalize(t, dim=-1).cross(n, dim=-1), angle)
    assert abs(normal_loss(tilted, n).item() - (1 - math.cos(angle))) < 1e-5
    w = torch.cat([torch.ones(150), torch.zeros(150)])
    mixed = torch.cat([n[:150], -n[150:]])
    assert normal_loss(mixed, n, w).item() < 1e-6  # masked rows do not count
    zero = torch.zeros(2, 3, requires_grad=True)  # a vanishing gradient: finite loss and gradient
    normal_loss(zero, n[:2]).backward()
    assert torch.isfinite(zero.grad).all()
    with pytest.raises(ValueError):
        normal_loss(n, n[:, :2])


def test_hair_bce_matches_torch():
    g = torch.Generator().manual_seed(0)
    p = 0.01 + 0.98 * torch.rand(2, 16, 16, generator=g)
    y = torch.rand(2, 16, 16, generator=g)
    torch.testing.assert_close(hair_bce(p, y), F.binary_cross_entropy(p, y))
    logits = torch.randn(2, 16, 16, generator=g) * 4
    torch.testing.assert_close(hair_bce(logits, y, logits=True),
                               F.binary_cross_entropy_with_logits(logits, y))
    valid = torch.rand(2, 16, 16, generator=g) > 0.5
    torch.testing.assert_close(hair_bce(p, y, valid=valid), F.binary_cross_entropy(p[valid], y[valid]))
    # Saturated probabilities stay finite, with finite gradients.
    q = torch.tensor([0.0, 1.0, 0.5], requires_grad=True)
    val = hair_bce(q, torch.tensor([1.0, 0.0, 1.0]))
    val.backward()
    assert torch.isfinite(val) and torch.isfinite(q.grad).all()


def test_density_and_image_terms():
    a, b = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.5, 2.0, 1.0])
    torch.testing.assert_close(density_l1(a, b), torch.tensor(2.5 / 3))
    torch.testing.assert_close(density_l1(a, b, mask=torch.tensor([1.0, 1.0, 0.0])), torch.tensor(0.25))
    x, y = torch.rand(2, 3, 8, 8), torch.rand(2, 3, 8, 8)
    torch.testing.assert_close(image_mse(x, y), F.mse_loss(x, y))
    with pytest.raises(ValueError):
        image_mse(x, y[:, :2])


def test_occupancy_gradient_does_not_vanish_where_the_density_l1_does():
    """A surface 10 cm off (10 β): the density L1's pull is ~e^(−10) of its near-surface value,
    the occupancy term's stays ~1/τ; right signs give a small loss, wrong ones a large one."""
    from panohair.render.sdf2dens import sdf_to_density

    beta = 0.01
    s = torch.tensor([0.10], requires_grad=True)  # student: outside by 10 cm; teacher: inside
    teacher = torch.tensor([1.0])
    density_l1(sdf_to_density(s, beta), sdf_to_density(torch.tensor([-0.01]), beta)).backward()
    far_density_grad = s.grad.abs().item()
    near = torch.tensor([0.0], requires_grad=True)
    density_l1(sdf_to_density(near, beta), sdf_to_density(torch.tensor([-0.01]), beta)).backward()
    s.grad = None
    occupancy_bce(s, teacher).backward()
    assert s.grad.item() > 0  # a descent step lowers s: the point moves inside
    assert s.grad.abs().item() > 0.9 / 0.02 and far_density_grad < 1e-3 * near.grad.abs().item()
    right = occupancy_bce(torch.tensor([-0.1, 0.1]), torch.tensor([1.0, 0.0]))
    wrong = occupancy_bce(torch.tensor([0.1, -0.1]), torch.tensor([1.0, 0.0]))
    assert right < 0.01 and wrong > 4.9
    with pytest.raises(ValueError):
        occupancy_bce(torch.zeros(3), torch.zeros(2))


def test_density_schedule_endpoints():
    assert density_schedule(0, 20000) == 1.0
    assert density_schedule(20000, 20000) == 0.0
    assert density_schedule(50000, 20000) == 0.0
    assert abs(density_schedule(10000, 20000) - 0.5) < 1e-12
    vals = [density_schedule(t, 20000) for t in range(0, 20001, 1000)]
    assert all(u >= v for u, v in itertools.pairwise(vals))


def test_total_loss_combines_weighted_terms():
    w = LossWeights()
    terms = {"density": torch.tensor(1.0), "image": torch.tensor(2.0), "projection": torch.tensor(0.5)}
    torch.testing.assert_close(total_loss(terms, w, step=0), torch.tensor(1e-4 + 2.0 + 5.0))
    torch.testing.assert_close(total_loss(terms, w, step=25000), torch.tensor(7.0))
    parts = weighted_terms({"eikonal": torch.tensor(1.0), "tangential": torch.tensor(0.1),
                            "occupancy": torch.tensor(1.0)}, w, 0)
    torch.testing.assert_close(parts["occupancy"], torch.tensor(1.0))
    torch.testing.assert_close(weighted_terms({"occupancy": torch.tensor(1.0)}, w, 25000)["occupancy"], torch.tensor(0.0))
    torch.testing.assert_close(parts["eikonal"], torch.tensor(0.01))
    torch.testing.assert_close(parts["tangential"], torch.tensor(1.0))
    assert total_loss({}, w, 0).item() == 0.0
    with pytest.raises(KeyError):
        total_loss({"imgae": torch.tensor(1.0)}, w, 0)


def test_empty_views_give_finite_gradients_under_a_large_weight():
    # A view whose points all fall outside it used to divide by a tiny floor: 1/tiny times a loss
    # weight of 10 overflowed to inf in backward, and inf · (weight 0) poisoned every gradient.
    import torch

    from panohair.geometry.cameras import orbit_poses
    from panohair.train.losses import projection_loss

    cams = orbit_poses(2)
    pts = torch.tensor([[0.0, 0.0, 0.3], [0.02, 0.01, 0.3]])
    ori = torch.randn(2, 3, requires_grad=True)
    theta = torch.rand(2, 16, 16)
    weight = torch.ones(2, 16, 16)
    weight[1] = 0.0  # view 1 sees nothing valid
    loss, stats = projection_loss(pts, ori, cams, theta, weight)
    (10.0 * loss).backward()
    assert int(stats["valid"][1]) == 0
    assert torch.isfinite(ori.grad).all()
