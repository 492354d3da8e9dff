import pytest
import torch
from _sphere import RADIUS, ray_sphere, sphere_sdf

from panohair.geometry.cameras import camera_vector, frontal_camera, yaw_pitch_pose
from panohair.render.rays import camera_rays
from panohair.render.surface import find_surface, first_sign_change
from panohair.render.volume import stratified_depths


def _rays():
    c = camera_vector(yaw_pitch_pose(torch.tensor([0.0, 1.0]), torch.tensor([0.0, -0.2])))
    return camera_rays(c, 64)


@pytest.mark.parametrize("n, jitter", [(64, False), (96, True)])
def test_first_sign_change_on_sphere(n, jitter):
    o, d = _rays()
    g = torch.Generator().manual_seed(0) if jitter else None
    t = stratified_depths(2.25, 3.3, n, o.shape[:2], g)
    sdf = sphere_sdf(o[:, :, None] + t[..., None] * d[:, :, None])
    t_hit, hit = first_sign_change(sdf, t)
    t_true, hit_true, cos = ray_sphere(o, d)
    p = o + t_hit[..., None] * d
    # Interpolation alone: within Δ²/(8r) ≈ 1e-4 of the surface (bound 1e-3).
    assert ((p[hit].norm(dim=-1) - RADIUS).abs() < 1e-3).all()
    assert (hit <= hit_true).all()  # no false hits
    assert hit.sum() >= 0.99 * hit_true.sum()  # only grazing rays that slip between samples miss
    # Depth along the ray is as good away from grazing incidence (there ∂s/∂t → 0).
    assert ((t_hit.double() - t_true).abs()[hit & (cos > 0.2)] < 1e-3).all()
    torch.testing.assert_close(t_hit[~hit], t[..., -1][~hit])  # misses: far end, finite


def test_find_surface_with_and_without_refinement():
    o, d = _rays()
    t = stratified_depths(2.25, 3.3, 64, o.shape[:2])
    raw = find_surface(sphere_sdf, o, d, t)
    ref = find_surface(sphere_sdf, o, d, t, refine_steps=3)
    assert torch.equal(raw.hit, ref.hit) and raw.points.shape == (2, 4096, 3)
    e_raw = (raw.points[raw.hit].norm(dim=-1) - RADIUS).abs()
    e_ref = (ref.points[ref.hit].norm(dim=-1) - RADIUS).abs()
    assert e_raw.max() < 1e-3
    assert e_ref.max() < 1e-5  # float32 round-off level
    assert e_ref.mean() < 0.1 * e_raw.mean()
    # Given samples give the same answer as evaluating them.
    sdf = sphere_sdf(o[:, :, None] + t[..., None] * d[:, :, None])
    given = find_surface(None, o, d, t, sdf=sdf)
    torch.testing.assert_close(given.t, raw.t)
    torch.testing.assert_close(given.points, o + given.t[..., None] * d)
    assert torch.isfinite(ref.points).all()
    with pytest.raises(ValueError):
        find_surface(None, o, d, t)
    with pytest.raises(ValueError):
        find_surface(None, o, d, t, sdf=sdf, refine_steps=1)


def test_first_crossing_semantics():
    t = torch.arange(6.0).expand(5, 6)
    sdf = torch.tensor([
        [1.0, 0.5, -0.5, 0.5, -1.0, -2.0],   # enters at 1.5, re-enters later: first counts
        [-1.0, -0.5, 1.0, 3.0, -1.0, 2.0],   # starts inside: only the entry at 3.75 counts
        [1.0, 2.0, 3.0, 2.0, 1.0, 0.5],      # never enters
        [2.0, 0.0, -1.0, -1.0, -1.0, -1.0],  # touches 0 exactly at t = 1
        [-1.0, 1.0, 2.0, 1.0, 0.5, 1.0],     # exits only (inside → outside): no entry
    ])
    t_hit, hit = first_sign_change(sdf, t)
    assert hit.tolist() == [True, True, False, True, False]
    torch.testing.assert_close(t_hit, torch.tensor([1.5, 3.75, 5.0, 1.0, 5.0]))
    t_hit2, _ = first_sign_change(sdf, t, miss_depth=-1.0)
    assert t_hit2[2] == -1.0
    with pytest.raises(ValueError):
        first_sign_change(sdf, t[:, :5])


def test_gradcheck_interpolation():
    g = torch.Generator().manual_seed(0)
    t = torch.sort(torch.rand(4, 8, dtype=torch.float64, generator=g), -1).values
    sdf = torch.linspace(0.4, -0.3, 8, dtype=torch.float64).expand(4, 8).clone()
    sdf += 0.02 * torch.rand(4, 8, dtype=torch.float64, generator=g)
    sdf[3] = 1.0  # a ray without a crossing: zero gradient, finite
    sdf.requires_grad_()
    t.requires_grad_()
    assert torch.autograd.gradcheck(lambda s, tt: first_sign_change(s, tt)[0], (sdf, t))
    # Crossing depth of a line s = a − b·t is a/b: gradient w.r.t. the two bracketing samples.
    s2 = torch.tensor([[0.3, 0.1, -0.1, -0.3]], dtype=torch.float64, requires_grad=True)
    t2 = torch.tensor([[0.0, 1.0, 2.0, 3.0]], dtype=torch.float64)
    th, _ = first_sign_change(s2, t2)
    th.sum().backward()
    torch.testing.assert_close(th, torch.tensor([1.5], dtype=torch.float64))
    # t* = t1 + s1/(s1 − s2): ∂/∂s1 = −s2/(s1 − s2)² = 2.5, ∂/∂s2 = s1/(s1 − s2)² = 2.5
    torch.testing.assert_close(s2.grad, torch.tensor([[0.0, 2.5, 2.5, 0.0]], dtype=torch.float64))


def test_gradcheck_find_surface_parameters():
    o, d = camera_rays(frontal_camera(), 4)
    o, d = o.double(), d.double()
    t = stratified_depths(2.25, 3.3, 40, o.shape[:2], dtype=torch.float64)

    def f(r, steps):
        return find_surface(lambda p: sphere_sdf(p, r), o, d, t, refine_steps=steps).points

    r = torch.tensor(0.45, dtype=torch.float64, requires_grad=True)
    hit = find_surface(lambda p: sphere_sdf(p, r), o, d, t).hit
    assert hit.any() and not hit.all()
    # Without refinement the bracket is the given samples: the result is smooth in r and its
    # gradient exact. (With refinement the bracket ends move with r but carry no gradient, so a
    # finite difference sees more than the chord gradient; instead that gradient approaches the
    # implicit derivative −(∂s/∂r)/(∂s/∂t) = −r/√(b² − c) of the sphere as the bracket shrinks.)
    assert torch.autograd.gradcheck(lambda x: f(x, 0), (r,))
    b = (o * d).sum(-1)
    root = (b * b - ((o * o).sum(-1) - r.detach() ** 2)).sqrt()
    tt = find_surface(lambda p: sphere_sdf(p, r), o, d, t, refine_steps=4).t
    (g,) = torch.autograd.grad(tt[hit].sum(), r)
    torch.testing.assert_close(g, -(r.detach() / root)[hit].sum(), rtol=1e-3, atol=0)
