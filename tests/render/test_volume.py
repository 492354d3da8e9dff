import math

import pytest
import torch
from _sphere import RADIUS, ray_sphere, sphere_sdf

from panohair.geometry.cameras import camera_vector, frontal_camera, yaw_pitch_pose
from panohair.render.rays import camera_rays
from panohair.render.sdf2dens import sdf_to_density
from panohair.render.volume import (
    composite,
    importance_depths,
    intervals,
    march,
    render_rays,
    sample_pdf,
    stratified_depths,
)

NEAR, FAR = 2.25, 3.3


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------

def test_stratified_depths():
    n = 48
    delta = (FAR - NEAR) / (n - 1)
    t = stratified_depths(NEAR, FAR, n, (2, 5), torch.Generator().manual_seed(0))
    assert t.shape == (2, 5, n) and t.dtype == torch.float32
    k = torch.arange(n)
    lo, hi = NEAR + k * delta, NEAR + (k + 1) * delta
    assert ((t >= lo - 1e-6) & (t <= hi + 1e-6)).all()
    assert (t.diff(dim=-1) > 0).all()
    assert t.std(dim=(0, 1)).min() > 0  # jittered per ray
    assert torch.equal(t, stratified_depths(NEAR, FAR, n, (2, 5), torch.Generator().manual_seed(0)))
    assert not torch.equal(t, stratified_depths(NEAR, FAR, n, (2, 5), torch.Generator().manual_seed(1)))
    mid = stratified_depths(NEAR, FAR, n, (1,))
    torch.testing.assert_close(mid[0], NEAR + (k + 0.5) * delta)
    # Per-ray bounds
    near = torch.tensor([[1.0, 2.0]])
    t2 = stratified_depths(near, near + 1.0, 3, (1, 2))
    torch.testing.assert_close(t2, torch.tensor([[[1.25, 1.75, 2.25], [2.25, 2.75, 3.25]]]))
    with pytest.raises(ValueError):
        stratified_depths(NEAR, FAR, 1, (1,))


def test_sample_pdf_inverse_cdf():
    bins = torch.tensor([[0.0, 1.0, 2.0, 4.0]])
    w = torch.tensor([[1.0, 2.0, 1.0]])
    t = sample_pdf(bins, w, 4000)
    assert t.shape == (1, 4000)
    frac = [((t >= a) & (t < b)).float().mean().item() for a, b in [(0, 1), (1, 2), (2, 4)]]
    assert frac == pytest.approx([0.25, 0.5, 0.25], abs=1e-3)
    # Inside a bin the samples are uniform (linear interpolation of the CDF).
    in_last = t[(t >= 2) & (t < 4)]
    assert in_last.mean().item() == pytest.approx(3.0, abs=2e-3)
    tr = sample_pdf(bins, w, 4000, torch.Generator().manual_seed(0))
    assert ((tr >= 0) & (tr <= 4)).all()
    assert ((tr >= 1) & (tr < 2)).float().mean().item() == pytest.approx(0.5, abs=0.03)


def test_importance_pooling_matches_panohead_scheme():
    # 8 coarse samples, a single opaque interval (index 3): max-pool → [0,0,0,1,1,0,0,0],
    # avg-pool → [0,0,.5,1,.5,0,0], + 0.01, entries 1..5 → [.01,.51,1.01,.51,.01] over the five
    # intervals between coarse midpoints m0..m5.
    t = torch.arange(8, dtype=torch.float64)[None]
    w = torch.zeros(1, 7, dtype=torch.float64)
    w[0, 3] = 1.0
    n = 20000
    tf = importance_depths(t, w, n)
    mids = 0.5 * (t[0, 1:] + t[0, :-1])
    expected = torch.tensor([0.01, 0.51, 1.01, 0.51, 0.01], dtype=torch.float64) + 1e-5
    expected = expected / expected.sum()
    frac = torch.stack([((tf >= mids[i]) & (tf < mids[i + 1])).double().mean() for i in range(5)])
    torch.testing.assert_close(frac, expected, atol=2e-4, rtol=0)
    assert not tf.requires_grad


def _sphere_coarse(res=24, generator=None, n=48):
    c = frontal_camera()
    o, d = camera_rays(c, res)
    t = stratified_depths(NEAR, FAR, n, o.shape[:2], generator)
    pts = o[:, :, None] + t[..., None] * d[:, :, None]
    m = march(sphere_sdf(pts), t, None, lambda s: sdf_to_density(s, 1e-3))
    return o, d, t, m


def test_importance_samples_concentrate_at_surface():
    g = torch.Generator().manual_seed(0)
    o, d, t, m = _sphere_coarse(generator=g)
    t_true, hit, cos = ray_sphere(o, d)
    sel = hit & (cos > 0.3)
    assert sel.sum() > 100
    tf = importance_depths(t, m["weights"], 48, g)
    assert tf.shape == (1, 24 * 24, 48)
    delta = (FAR - NEAR) / 47
    err = (tf.double() - t_true[..., None]).abs()[sel]
    # PanoHead's max-pool + avg-pool spreads the pdf over about three coarse intervals around the
    # opaque one, so the fine samples sit within ~1.5 Δ of the surface (uniform sampling would put
    # 3Δ/(far − near) ≈ 6 % there) ...
    assert (err < 1.5 * delta).double().mean() > 0.7
    assert err.median() < delta
    # ... and resolve it ~10× finer than the coarse grid: the merged samples bracketing the true
    # surface are a small fraction of Δ apart.
    merged = torch.sort(torch.cat([t, tf], -1), -1).values.double()
    tt = t_true[..., None]
    before = torch.where(merged <= tt, merged, torch.full_like(merged, -1e9)).max(-1).values
    after = torch.where(merged > tt, merged, torch.full_like(merged, 1e9)).min(-1).values
    gap = (after - before)[sel]
    assert gap.median() < 0.2 * delta and gap.max() < delta
    # Missed rays: the 0.01 floor spreads samples over the whole range.
    miss = ~hit
    spread = tf[miss].max(-1).values - tf[miss].min(-1).values
    assert spread.min() > 0.5 * (FAR - NEAR)
    # Determinism
    g2 = torch.Generator().manual_seed(0)
    o2, d2, t2, m2 = _sphere_coarse(generator=g2)
    assert torch.equal(importance_depths(t2, m2["weights"], 48, g2), tf)
    g3 = torch.Generator().manual_seed(0)
    _sphere_coarse(generator=g3)
    g3.manual_seed(7)
    assert not torch.equal(importance_depths(t, m["weights"], 48, g3), tf)


# --------------------------------------------------------------------------------------------
# Compositing
# --------------------------------------------------------------------------------------------

def test_composite_closed_form():
    k, sigma, delta = 10, 3.0, 0.1
    dens = torch.full((2, k), sigma, dtype=torch.float64)
    deltas = torch.full((2, k), delta, dtype=torch.float64)
    t = torch.arange(k, dtype=torch.float64).expand(2, k) * delta
    vals = torch.rand(2, k, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    out = composite(dens, t, deltas, vals)
    i = torch.arange(k, dtype=torch.float64)
    a = 1 - math.exp(-sigma * delta)
    w = torch.exp(-sigma * delta * i) * a
    torch.testing.assert_close(out["weights"], w.expand(2, k))
    torch.testing.assert_close(out["opacity"], torch.full((2,), 1 - math.exp(-sigma * delta * k), dtype=torch.float64))
    torch.testing.assert_close(out["values"], (w[None, :, None] * vals).sum(1))
    torch.testing.assert_close(out["depth"], (w * t[0]).sum().expand(2) / out["opacity"])
    # Same as the product form Π (1 − α_j).
    alpha = 1 - torch.exp(-dens * deltas)
    trans = torch.cumprod(torch.cat([torch.ones(2, 1, dtype=torch.float64), 1 - alpha[:, :-1]], 1), 1)
    torch.testing.assert_close(out["weights"], trans * alpha)


def test_composite_empty_and_opaque_rays():
    t = torch.tensor([[2.3, 2.5, 2.7, 2.9]] * 3)
    deltas = torch.full((3, 4), 0.2)
    dens = torch.zeros(3, 4)
    dens[1, 1] = 1e9  # opaque second interval
    dens[2] = 1e12  # opaque everywhere: only the first interval counts
    out = composite(dens, t, deltas, torch.ones(3, 4, 1))
    assert out["opacity"][0] == 0 and out["depth"][0] == pytest.approx(2.9)  # empty → far end
    assert out["depth"][1] == pytest.approx(2.5) and out["opacity"][1] == pytest.approx(1.0)
    torch.testing.assert_close(out["weights"][2], torch.tensor([1.0, 0, 0, 0]))
    assert torch.isfinite(out["values"]).all()
    out_inf = composite(dens, t, deltas, empty_depth=float("inf"))
    assert out_inf["depth"][0] == float("inf") and "values" not in out_inf
    # Finite gradients through huge densities and empty rays.
    d = dens.clone().requires_grad_()
    res = composite(d, t, deltas, torch.ones(3, 4, 1))
    (res["depth"].sum() + res["values"].sum()).backward()
    assert torch.isfinite(d.grad).all()


def test_gradcheck_composite_and_march():
    g = torch.Generator().manual_seed(0)
    dens = (torch.rand(3, 6, dtype=torch.float64, generator=g) * 5).requires_grad_()
    vals = torch.rand(3, 6, 2, dtype=torch.float64, generator=g).requires_grad_()
    t = torch.sort(torch.rand(3, 7, dtype=torch.float64, generator=g) + 2, -1).values
    tm, dl = intervals(t)

    def f(sig, v):
        o = composite(sig, tm, dl, v)
        return o["values"], o["depth"], o["opacity"], o["weights"]

    assert torch.autograd.gradcheck(f, (dens, vals))
    # (Depth is discontinuous at opacity 0, where it switches to the fill value: empty rays are
    # checked for finite gradients in test_composite_empty_and_opaque_rays.)

    # march with the SDF → density activation: w.r.t. the SDF samples, the values and β.
    sdf = (torch.rand(3, 7, dtype=torch.float64, generator=g) - 0.5).mul(0.1).requires_grad_()
    v7 = torch.rand(3, 7, 2, dtype=torch.float64, generator=g).requires_grad_()
    beta = torch.tensor(0.02, dtype=torch.float64, requires_grad=True)

    def h(s, v, b):
        o = march(s, t, v, lambda x: sdf_to_density(x, b))
        return o["values"], o["depth"], o["opacity"]

    assert torch.autograd.gradcheck(h, (sdf, v7, beta))


# --------------------------------------------------------------------------------------------
# render_rays
# --------------------------------------------------------------------------------------------

BETA = 1e-4
"""Sharp enough for the analytic silhouette: a Laplace density's halo makes rays that pass the
sphere at distance b > r opaque until exp(−(b − r)/β)·√(2πr/β)/2 ≈ ln 2, a dilation of
≈ β·ln(√(2πr/β)/(2 ln 2)): 4.6β = 0.0005 (IoU ≈ 0.997) here, but 2.9β = 0.009 (IoU ≈ 0.94)
at β = 3e-3."""


def _sdf_field(p):
    return sphere_sdf(p), torch.ones(*p.shape[:-1], 3, dtype=p.dtype)


def _sdf_act(s):
    return sdf_to_density(s, BETA)


def _check_sphere_render(c, generator):
    o, d = camera_rays(c, 128)
    out = render_rays(_sdf_field, o, d, generator=generator, activation=_sdf_act, chunk=8192)
    t_true, hit, cos = ray_sphere(o, d)
    mask = out.opacity > 0.5
    iou = (mask & hit).sum().item() / (mask | hit).sum().item()
    assert iou >= 0.99
    both = mask & hit
    err = (out.depth.double() - t_true).abs()
    assert err[both].mean() < 0.01 * RADIUS
    torch.testing.assert_close(out.values, out.opacity[..., None].expand(-1, -1, 3))
    assert (out.t_samples.diff(dim=-1) >= 0).all()
    return out, err, both, cos, o, d


def test_sphere_silhouette_and_depth_frontal():
    out, err, both, cos, o, d = _check_sphere_render(frontal_camera(), None)
    # Away from grazing incidence every pixel is within 1 % of the radius.
    assert err[both & (cos >= 0.2)].max() < 0.01 * RADIUS
    # At grazing incidence the soft surface itself ends rays early; there the renderer must agree
    # with a dense (8000-interval) quadrature of the same density.
    ring = torch.nonzero(both[0] & (cos[0] < 0.2))[:, 0]
    assert len(ring) > 100
    od, dd = o[:, ring].double(), d[:, ring].double()
    t = torch.linspace(NEAR, FAR, 8001, dtype=torch.float64).expand(1, len(ring), -1)
    s = sphere_sdf(od[:, :, None] + t[..., None] * dd[:, :, None])
    ref = march(s, t, None, lambda x: sdf_to_density(x, BETA))
    assert (out.depth[:, ring].double() - ref["depth"]).abs().max() < 0.01 * RADIUS


def test_sphere_silhouette_and_depth_off_axis():
    c = camera_vector(yaw_pitch_pose(torch.tensor([1.0]), torch.tensor([0.0])))
    _check_sphere_render(c, torch.Generator().manual_seed(0))


def test_render_rays_chunking_dict_values_and_determinism():
    c = camera_vector(yaw_pitch_pose(torch.tensor([0.0, 2.0]), torch.tensor([0.0, 0.1])))
    o, d = camera_rays(c, 12)

    def field(p):
        s = sphere_sdf(p)
        return s, {"rgb": torch.sigmoid(p * 3), "label": (p[..., 1:2] > 0).float()}

    kw = dict(activation=lambda s: sdf_to_density(s, 0.01), n_coarse=16, n_fine=16)
    a = render_rays(field, o, d, generator=torch.Generator().manual_seed(5), **kw)
    b = render_rays(field, o, d, generator=torch.Generator().manual_seed(5), chunk=7, **kw)
    assert a.values["rgb"].shape == (2, 144, 3) and a.values["label"].shape == (2, 144, 1)
    for k in ("depth", "opacity", "weights", "t", "t_samples", "raw"):
        torch.testing.assert_close(getattr(a, k), getattr(b, k))
    torch.testing.assert_close(a.values["rgb"], b.values["rgb"])
    assert a.weights.shape == (2, 144, 31) and a.t_samples.shape == (2, 144, 32)
    cc = render_rays(field, o, d, generator=torch.Generator().manual_seed(6), **kw)
    assert not torch.equal(a.t_samples, cc.t_samples)
    # Density fields (no activation), tensor values, coarse only
    dens = render_rays(lambda p: (sdf_to_density(sphere_sdf(p), 0.01), p), o, d, n_coarse=32, n_fine=0)
    assert dens.values.shape == (2, 144, 3) and dens.t_samples.shape == (2, 144, 32)
    assert ((dens.opacity > 0.5) == (a.opacity > 0.5)).float().mean() > 0.95
    with pytest.raises(ValueError):
        render_rays(lambda p: (p[..., 0, None], None), o, d, n_coarse=8, n_fine=0)
    with pytest.raises(ValueError):
        render_rays(field, o[0], d[0])


def test_gradcheck_render_rays_field_parameters():
    c = frontal_camera()
    o, d = camera_rays(c, 3)
    o, d = o.double(), d.double()
    radius = torch.tensor(0.6, dtype=torch.float64, requires_grad=True)
    colour = torch.tensor([0.2, 0.7], dtype=torch.float64, requires_grad=True)
    beta = torch.tensor(0.05, dtype=torch.float64, requires_grad=True)

    def f(r, col, b):
        field = lambda p: (sphere_sdf(p, r), col.expand(*p.shape[:-1], 2) * p[..., :1])
        out = render_rays(field, o, d, n_coarse=12, n_fine=0, activation=lambda s: sdf_to_density(s, b))
        return out.values, out.depth, out.opacity

    assert torch.autograd.gradcheck(f, (radius, colour, beta))
    # With importance samples the fine depths carry no gradient but the rest does.
    out = render_rays(lambda p: (sphere_sdf(p, radius), None), o, d, n_coarse=12, n_fine=12,
                      activation=lambda s: sdf_to_density(s, beta))
    out.depth.sum().backward()
    assert radius.grad is not None and torch.isfinite(radius.grad) and radius.grad.abs() > 0
