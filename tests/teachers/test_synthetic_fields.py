"""Synthetic teacher: latent → parameters → exact fields → true strands.

Every test here can fail: each checks a number against a stated bound (see the asserts), and the
numbers that matter are printed (run with ``-s`` to see them).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panohair.teachers.synthetic import (
    FAMILIES,
    NUM_PARAMS,
    PARAM_SPECS,
    SyntheticHeads,
    family_of,
    family_shares,
    latent_from_seed,
    params_from_latent,
    params_from_seed,
    projection_matrix,
    sample_scalp_roots,
    trace_strands,
)

# One seed per family (seeds 0–99): short crop, swept back, fringe, long straight, long wavy/curly,
# side part, bob, thin/receding.
FAMILY_SEEDS = [0, 2, 3, 4, 8, 10, 21, 72]
BOX_LO = torch.tensor([-0.33, -0.5, -0.33])
BOX_HI = torch.tensor([0.33, 0.35, 0.33])


def _box_points(n: int, m: int, seed: int, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (BOX_LO + (BOX_HI - BOX_LO) * torch.rand(n, m, 3, generator=g)).to(dtype)


def _project(fn_grad, x: torch.Tensor, iters: int = 8) -> torch.Tensor:
    """Newton steps x ← x − s ∇s / |∇s|² (clamped), toward the zero set of s."""
    for _ in range(iters):
        s, g = fn_grad(x)
        step = (s / (g * g).sum(-1).clamp_min(1e-6)).clamp(-0.2, 0.2)
        x = (x - step.unsqueeze(-1) * g).detach()
    return x


def _hair_surface_points(heads: SyntheticHeads, m: int, seed: int) -> torch.Tensor:
    """Points on the visible hair surface (hair_sdf ≈ 0, outside the head): list of (K_i, 3)."""
    x = _project(heads.hair_sdf_grad, _box_points(len(heads), m, seed))
    with torch.no_grad():
        hair, head = heads.hair_sdf(x), heads.head_sdf(x)
    keep = (hair.abs() < 1e-4) & (head > 2e-3)
    return [x[i][keep[i]] for i in range(len(heads))]


@pytest.fixture(scope="module")
def heads() -> SyntheticHeads:
    return SyntheticHeads.from_seed(FAMILY_SEEDS)


# ---------------------------------------------------------------------------------------------
# latents and parameters

def test_latent_and_params_deterministic():
    z1, z2 = latent_from_seed([3, 7]), latent_from_seed([3, 7])
    assert z1.shape == (2, 512) and z1.dtype == torch.float32
    assert torch.equal(z1, z2)
    assert torch.equal(z1[0], latent_from_seed(3)[0])
    assert not torch.equal(z1[0], z1[1])
    p1, p2 = params_from_latent(z1).as_tensor(), params_from_latent(z2).as_tensor()
    assert p1.shape == (2, NUM_PARAMS)
    assert torch.equal(p1, p2)
    assert (p1[0] != p1[1]).all()


def test_projection_orthonormal_and_params_uniform():
    m = projection_matrix(dtype=torch.float64)
    assert m.shape == (NUM_PARAMS, 512)
    torch.testing.assert_close(m @ m.t(), torch.eye(NUM_PARAMS, dtype=torch.float64), atol=1e-12, rtol=0)
    params = params_from_seed(range(1000))
    t, q = params.as_tensor(), params.quantiles()
    for i, (name, lo, hi, _) in enumerate(PARAM_SPECS):
        assert lo <= t[:, i].min() and t[:, i].max() <= hi, name
    # q = Φ(u) with u ~ N(0, I): uniform on (0, 1): mean 1/2, std 1/√12 ≈ 0.289
    assert (q.mean(0) - 0.5).abs().max() < 0.04
    assert (q.std(0) - 12 ** -0.5).abs().max() < 0.03
    # independent: small correlations
    c = torch.corrcoef(q.t())
    assert (c - torch.eye(NUM_PARAMS)).abs().max() < 0.15


def test_family_shares_each_at_least_3_percent():
    shares = family_shares(range(1000))
    print("\nfamily shares over seeds 0-999:", {k: round(v, 3) for k, v in shares.items()})
    assert set(shares) == set(FAMILIES)
    assert abs(sum(shares.values()) - 1.0) < 1e-9
    for fam, share in shares.items():
        assert share >= 0.03, (fam, share)
    assert family_of(params_from_seed(FAMILY_SEEDS)) == [
        "short crop", "swept back", "fringe", "long straight", "long wavy/curly", "side part", "bob",
        "thin/receding"]


# ---------------------------------------------------------------------------------------------
# determinism and smoothness of the fields

def test_fields_deterministic_and_seed_dependent():
    x = _box_points(2, 3000, 1)
    a, b = SyntheticHeads.from_seed([5, 9]), SyntheticHeads.from_seed([5, 9])
    for name in ("sdf", "head_sdf", "hair_sdf", "orientation", "albedo", "hair_label"):
        fa, fb = getattr(a, name)(x), getattr(b, name)(x)
        assert torch.equal(fa, fb), name
    c = SyntheticHeads.from_seed([6, 9])
    assert not torch.equal(a.sdf(x)[0], c.sdf(x)[0])
    assert torch.equal(a.sdf(x)[1], c.sdf(x)[1])


def test_small_latent_change_gives_small_field_change(heads):
    """z' = z + δ·ε: the SDF moves by ≪ 1e-2 everywhere; the orientation changes proportionally to δ.

    Bounds (δ = 1e-3): max |Δsdf| < 1e-2 on box points; on hair-surface points (sign-free)
    median |Δo| < 5e-3 and 95th percentile < 5e-2, and halving δ halves them (differentiable
    regime). Isolated points can change more: curly hair's phase 2πf·ℓ makes o sensitive to the
    curl frequency, and points next to a surface crease (hard min / max of parts) can switch sides.
    """
    z = latent_from_seed(FAMILY_SEEDS)
    eps = torch.randn(z.shape, generator=torch.Generator().manual_seed(11))
    x = _box_points(len(heads), 4000, 2)
    surf = _hair_surface_points(heads, 3000, 3)
    o1 = [heads.select(i).orientation(p.unsqueeze(0))[0] for i, p in enumerate(surf)]
    stats = {}
    for delta in (1e-3, 5e-4):
        h2 = SyntheticHeads.from_latent(z + delta * eps)
        d_sdf = (h2.sdf(x) - heads.sdf(x)).abs().max().item()
        diffs = []
        for i, p in enumerate(surf):
            o2 = h2.select(i).orientation(p.unsqueeze(0))[0]
            diffs.append(torch.minimum((o1[i] - o2).norm(dim=-1), (o1[i] + o2).norm(dim=-1)))
        d = torch.cat(diffs)
        stats[delta] = (d_sdf, d.median().item(), d.quantile(0.95).item(), d.max().item())
        print(f"\nδ = {delta:.0e}: max |Δsdf| {d_sdf:.2e}; |Δo| median {stats[delta][1]:.2e}, "
              f"p95 {stats[delta][2]:.2e}, max {stats[delta][3]:.2f}")
    d_sdf, med, p95, _ = stats[1e-3]
    assert d_sdf < 1e-2
    assert med < 5e-3 and p95 < 5e-2
    assert 1.6 < p95 / stats[5e-4][2] < 2.4
    assert 1.6 < d_sdf / stats[5e-4][0] < 2.4


def test_interpolation_morphs_smoothly():
    z = latent_from_seed([0, 8])  # short crop → long wavy/curly
    x = _box_points(1, 3000, 4)
    vals = []
    for k in range(21):
        t = k / 20
        zt = (1 - t) * z[:1] + t * z[1:]
        h = SyntheticHeads.from_latent(zt)
        vals.append((h.sdf(x)[0], h.params.as_tensor()[0]))
    for j in range(2):
        f = torch.stack([v[j] for v in vals])  # (21, K)
        steps = (f[1:] - f[:-1]).abs().amax(-1)  # (20,)
        total = (f[-1] - f[0]).abs().max()
        print(f"\ninterp[{j}]: max step {steps.max():.4f}, total {total:.4f}, ratio {steps.max() / total:.3f}")
        assert steps.max() < 0.25 * total


# ---------------------------------------------------------------------------------------------
# SDF quality, labels, orientation

def test_sdf_gradient_norm_near_surface():
    h = SyntheticHeads.from_seed(list(range(10)))
    x = _project(h.sdf_grad, _box_points(10, 2000, 5))
    s, g = h.sdf_grad(x)
    near = s.abs() < 0.01
    gn = g.norm(dim=-1)[near]
    share = ((gn >= 0.9) & (gn <= 1.1)).float().mean().item()
    print(f"\n|∇sdf| in [0.9, 1.1] for {100 * share:.1f} % of {int(near.sum())} near-surface points")
    assert near.float().mean() > 0.9
    assert share >= 0.95


def test_orientation_unit_tangent_and_along_level_sets_of_A(heads):
    for i, p in enumerate(_hair_surface_points(heads, 3000, 6)):
        hi = heads.select(i)
        assert p.shape[0] > 100
        p = p.unsqueeze(0)
        F = hi.flow(p)
        o, n, gA = F["orientation"], F["n_hair"], F["grad_A"]
        assert torch.allclose(o.norm(dim=-1), torch.ones(()), atol=1e-5)
        assert (o * n).sum(-1).abs().max() < 1e-3
        assert ((o * F["growth"]).sum(-1) >= 0).all()
        # exact region: |∇_s A| ≥ 0.25 / r (not the whorl, not a near level set of A such as the
        # curtain's front faces, where o falls back to "down")
        away = F["v"].norm(dim=-1) * F["r_axis"] >= 0.25 * (1 + 1e-4)
        print(f"\nseed {FAMILY_SEEDS[i]}: exact-A region {100 * away.float().mean():.1f} % of hair surface")
        assert away.float().mean() > 0.9
        degenerate = (F["v"].norm(dim=-1) * F["r_axis"] < 0.05) & (p[..., 1] < 0.0)
        if degenerate.any():
            assert (o[degenerate][:, 1] < -0.5).float().mean() > 0.9  # the fallback hangs down
        cosA = (o * gA).sum(-1).abs() / gA.norm(dim=-1)
        assert cosA[away].max() < 1e-3
        # the analytic ∇A is the gradient of strand_coordinate (autograd), away from the axis
        q = p.clone().requires_grad_(True)
        (g_auto,) = torch.autograd.grad(hi.strand_coordinate(q).sum(), q)
        rel = (g_auto - gA).norm(dim=-1) / gA.norm(dim=-1)
        assert rel[away].max() < 1e-3
        assert hi.orientation(p).shape == p.shape


def test_labels_agree_with_fields(heads):
    x = _project(heads.sdf_grad, _box_points(len(heads), 3000, 7))
    with torch.no_grad():
        s = heads.sdf(x)
        on = s.abs() < 1e-3
        head, hair = heads.head_sdf(x), heads.hair_sdf(x)
        lab = heads.hair_label(x)
        soft = heads.hair_label(x, soft=1e-4)
    assert torch.equal(lab.bool(), hair < head)
    clear = (hair - head).abs() > 1e-3
    assert ((soft > 0.5) == lab.bool())[clear].all()
    for i, fam in enumerate(family_of(heads.params)):
        pts, li = x[i][on[i]], lab[i][on[i]]
        top = pts[:, 1] > pts[:, 1].max() - 0.03
        face = (pts[:, 2] > 0.1) & (pts[:, 1] < 0.0) & (pts[:, 1] > -0.08) & (pts[:, 0].abs() < 0.05)
        assert face.sum() > 5 and (li[face] == 0).all()  # the face is skin
        if fam != "thin/receding":
            assert top.sum() > 5 and li[top].float().mean() > 0.95, fam  # hair covers the top
            assert li.float().mean() > 0.15, fam


def test_scalp_mask_and_roots(heads):
    g = torch.Generator().manual_seed(3)
    roots = sample_scalp_roots(heads, 64, g)
    again = sample_scalp_roots(heads, 64, torch.Generator().manual_seed(3))
    assert roots.shape == (len(heads), 64, 3)
    assert torch.equal(roots, again)
    assert heads.head_sdf(roots).abs().max() < 1e-4
    assert (heads.scalp_mask(roots) == 1).all()
    assert (heads.hair_sdf(roots) < 0).all()  # the scalp is the inner boundary of the hair
    # the face is never scalp
    face = torch.tensor([[0.0, -0.05, 0.2]]).expand(len(heads), 1, 3)
    face = _project(heads.head_sdf_grad, face.contiguous())
    assert (heads.scalp_mask(face) == 0).all()


# ---------------------------------------------------------------------------------------------
# gradients w.r.t. the latent

def test_gradients_reach_the_latent():
    z = latent_from_seed([4, 8]).requires_grad_(True)
    h = SyntheticHeads.from_latent(z)
    surf = _hair_surface_points(h.detach(), 1500, 8)
    k = min(p.shape[0] for p in surf)
    x = torch.stack([p[:k] for p in surf])
    (gz,) = torch.autograd.grad(h.sdf(x).sum(), z, retain_graph=True)
    assert torch.isfinite(gz).all() and gz.abs().sum() > 0
    w = torch.randn(x.shape, generator=torch.Generator().manual_seed(1))
    (go,) = torch.autograd.grad((h.orientation(x) * w).sum(), z, retain_graph=True)
    assert torch.isfinite(go).all() and go.abs().sum() > 0
    (ga,) = torch.autograd.grad(h.albedo(x).sum(), z)
    assert torch.isfinite(ga).all() and ga.abs().sum() > 0


def test_sdf_latent_derivative_matches_finite_differences():
    z = latent_from_seed([4]).double()
    x = _box_points(1, 500, 9, torch.float64)
    d = torch.randn(z.shape, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    zz = z.clone().requires_grad_(True)
    f = SyntheticHeads.from_latent(zz).sdf(x).sum()
    (g,) = torch.autograd.grad(f, zz)
    analytic = (g * d).sum().item()
    h = 1e-5
    with torch.no_grad():
        fp = SyntheticHeads.from_latent(z + h * d).sdf(x).sum().item()
        fm = SyntheticHeads.from_latent(z - h * d).sdf(x).sum().item()
    fd = (fp - fm) / (2 * h)
    print(f"\nd sdf/dz·d: autograd {analytic:.8f}, finite differences {fd:.8f}")
    assert abs(analytic - fd) <= 1e-6 * max(1.0, abs(fd))


# ---------------------------------------------------------------------------------------------
# dtype, device, shapes

def test_dtype_shapes_and_broadcast():
    h = SyntheticHeads.from_seed([1, 2])
    x = _box_points(2, 10, 10, torch.float64)
    assert h.sdf(x).dtype == torch.float64 and h.sdf(x).shape == (2, 10)
    assert h.orientation(x).shape == (2, 10, 3) and h.orientation(x).dtype == torch.float64
    assert h.albedo(x).shape == (2, 10, 3)
    a = h.albedo(x)
    assert (a >= 0).all() and (a <= 1).all()
    one = x[:1]
    assert h.sdf(one).shape == (2, 10)  # (1, M, 3) broadcast to both heads
    with pytest.raises(ValueError):
        h.sdf(torch.zeros(2, 10))
    with pytest.raises(ValueError):
        h.sdf(torch.zeros(3, 10, 3))
    with pytest.raises(ValueError):
        params_from_latent(torch.zeros(2, 7))


def test_everything_inside_the_exact_trigrid_region():
    """|x|, |z| ≤ 0.32 everywhere and y ≤ 0.33 (only the neck and long hair leave at the bottom),
    including the extreme corners of the parameter box."""
    lo = torch.tensor([sp[1] for sp in PARAM_SPECS])
    hi = torch.tensor([sp[2] for sp in PARAM_SPECS])
    q = torch.rand(32, NUM_PARAMS, generator=torch.Generator().manual_seed(0))
    q[0], q[1] = 1.0, 0.0
    q[2] = (torch.arange(NUM_PARAMS) % 2).float()
    q[3] = 1.0 - q[2]
    from panohair.teachers.synthetic import StyleParams
    h = SyntheticHeads(StyleParams.from_tensor(lo + (hi - lo) * q))
    u = torch.linspace(-0.5, 0.5, 101)
    a, b = torch.meshgrid(u, u, indexing="ij")
    planes = []
    for c in (0.32, -0.32):
        planes.append(torch.stack([torch.full_like(a, c), a, b], -1).reshape(-1, 3))
        planes.append(torch.stack([a, b, torch.full_like(a, c)], -1).reshape(-1, 3))
    planes.append(torch.stack([0.64 * a, torch.full_like(a, 0.33), 0.64 * b], -1).reshape(-1, 3))
    with torch.no_grad():
        s = h.sdf(torch.cat(planes).unsqueeze(0))
    assert s.min() > 0.0


def test_orientation_differentiable_wrt_points():
    h = SyntheticHeads.from_seed([4])
    x = _hair_surface_points(h, 500, 12)[0][:50].unsqueeze(0).clone().requires_grad_(True)
    o = h.orientation(x)
    (gx,) = torch.autograd.grad((o * torch.tensor([0.3, -1.0, 0.2])).sum(), x)
    assert torch.isfinite(gx).all() and gx.abs().sum() > 0


# ---------------------------------------------------------------------------------------------
# strands

def test_strands_stay_inside_and_follow_the_field():
    h = SyntheticHeads.from_seed([0, 4, 8])  # short crop, long straight, long curly
    roots = sample_scalp_roots(h, 100, torch.Generator().manual_seed(5))
    pts, lengths = trace_strands(h, roots, n_points=60, step=0.004, max_length=0.8)
    again, _ = trace_strands(h, roots, n_points=60, step=0.004, max_length=0.8)
    assert pts.shape == (3, 100, 60, 3) and lengths.shape == (3, 100)
    assert torch.equal(pts, again)
    flat = pts.flatten(1, 2)
    with torch.no_grad():
        inside = (h.hair_sdf(flat) <= 1e-3) & (h.head_sdf(flat) >= -1e-3)
    share_inside = inside.float().mean().item()
    seg = pts[:, :, 1:] - pts[:, :, :-1]
    mid = 0.5 * (pts[:, :, 1:] + pts[:, :, :-1])
    o = h.orientation(mid.flatten(1, 2)).view_as(seg)
    ln = seg.norm(dim=-1)
    valid = ln > 1e-6
    cos = ((seg / ln.clamp_min(1e-12).unsqueeze(-1)) * o).sum(-1).abs().clamp(max=1.0)
    mean_angle = torch.rad2deg(torch.acos(cos))[valid].mean().item()
    tip = (pts[:, :, -1] - pts[:, :, 0]).norm(dim=-1)
    long_hair_tip = tip[1:].median().item()
    print(f"\nstrands: inside {100 * share_inside:.2f} %, mean angle to o {mean_angle:.2f}°, "
          f"median length {lengths.median():.3f}, median tip-root distance {tip.median():.3f}")
    assert share_inside >= 0.99
    assert mean_angle < 5.0
    assert (lengths > 0.02).float().mean() > 0.8  # strands move away from their roots
    assert tip.median() > 0.05 and long_hair_tip > 0.1
    # equal arclength
    spacing = ln / (lengths.unsqueeze(-1) / 59).clamp_min(1e-9)
    ok = lengths > 0.02
    assert (spacing[ok] < 1.0 + 1e-3).all()
    # strands grow downward overall (gravity) and long hair reaches well below the head
    assert (pts[1:, :, -1, 1] < pts[1:, :, 0, 1]).float().mean() > 0.9
    assert pts[1, :, -1, 1].min() < -0.25


def test_true_strands_resolve_tight_curls_at_the_default_step():
    # seed 1008 is the standard set's tightest curl: at a 3 mm step most of its true strands
    # stopped at their first sharp turn (median 0.06 of 0.2); the default must have converged
    h = SyntheticHeads.from_seed([1008])
    roots = sample_scalp_roots(h, 30, torch.Generator().manual_seed(3))
    _, lengths = trace_strands(h, roots, n_points=10, max_length=0.2)
    _, finer = trace_strands(h, roots, n_points=10, step=0.0005, max_length=0.2)
    print(f"\ncurly true strands: mean length {lengths.mean():.4f} at the default step, {finer.mean():.4f} at 0.5 mm")
    assert abs(lengths.mean().item() - finer.mean().item()) <= 0.05 * finer.mean().item()
    assert lengths.median().item() > 0.1


def test_strands_start_at_given_fractions_of_the_hair_thickness():
    h = SyntheticHeads.from_seed([4])
    roots = sample_scalp_roots(h, 40, torch.Generator().manual_seed(2))
    frac = torch.linspace(0.1, 0.9, 40)[None]
    pts, _ = trace_strands(h, roots, n_points=20, step=0.004, max_length=0.3, fractions=frac)
    with torch.no_grad():
        thick = -h.hair_sdf(roots)
        _, g = h.head_sdf_grad(roots)
    height = ((pts[:, :, 0] - roots) * torch.nn.functional.normalize(g, dim=-1)).sum(-1)
    np.testing.assert_allclose(height.numpy(), (frac * thick.clamp_min(0)).numpy(), atol=1e-5)
    # the start height decides the layer, hence the path: a different fraction, another strand
    other, _ = trace_strands(h, roots, n_points=20, step=0.004, max_length=0.3, fractions=frac.flip(-1))
    assert not torch.allclose(pts, other)
    with pytest.raises(ValueError, match="fractions"):
        trace_strands(h, roots, fractions=frac[:, :5])


def test_the_carried_truth_bound_is_zero_on_the_surface_and_grows_with_depth_under_curls():
    """carried_truth_angle: 0 at the hair's outer surface (the point above is itself); under a
    straight style it stays small at depth; under tight curls the curl's phase below is out of
    step with the one above, so it grows with depth."""
    from panohair.teachers.synthetic.truth import carried_truth_angle, onto_hair_surface

    def inside_points(heads, n=3000):
        p = torch.rand(200 * n, 3, generator=torch.Generator().manual_seed(0)) - 0.5
        with torch.no_grad():
            head, hair = (a[0] for a in heads.sdf_parts(p[None]))
        p = p[(hair < 0) & (head > 0)][:n]
        return p, -heads.hair_sdf(p[None])[0].detach()

    curly, straight = SyntheticHeads.from_seed(1008), SyntheticHeads.from_seed(1009)  # curl 0.97 / 0.29
    p, depth = inside_points(curly)
    top = onto_hair_surface(curly, p)
    on = curly.hair_sdf(top[None])[0].abs() < 1e-4
    assert on.float().mean() > 0.98
    # (all but the points at the orientation's singularities, the crown whorl's axis: 0.1 %)
    assert carried_truth_angle(curly, top[on]).quantile(0.99) < 0.5
    a = carried_truth_angle(curly, p)
    assert a[depth < 0.005].mean() < 15 and a[depth > 0.015].mean() > 30
    q, _ = inside_points(straight)
    assert carried_truth_angle(straight, q).mean() < 5


def test_true_strands_say_what_ended_them():
    from panohair.teachers.synthetic.strands import STOP_REASONS

    h = SyntheticHeads.from_seed([4])  # long straight hair: most strands run to the hair's end
    roots = sample_scalp_roots(h, 60, torch.Generator().manual_seed(2))
    pts, lengths, reason = trace_strands(h, roots, n_points=20, step=0.004, max_length=0.3, reasons=True)
    plain_pts, plain_lengths = trace_strands(h, roots, n_points=20, step=0.004, max_length=0.3)
    assert torch.equal(pts, plain_pts) and torch.equal(lengths, plain_lengths)  # the same strands
    assert reason.shape == (1, 60) and reason.dtype == torch.int64
    capped = reason == STOP_REASONS.index("max_length")
    # a strand still growing at the cap is (to a step) max_length long; one that stopped is shorter
    assert capped.any() and (lengths[capped] > 0.3 - 0.004).all()
    assert (lengths[~capped] < 0.3 - 0.004 + 1e-6).all()
    # a shorter cap: the strands that ran past it before are now capped there, the others end as before
    _, _, short = trace_strands(h, roots, n_points=5, step=0.004, max_length=0.1, reasons=True)
    longer = lengths > 0.1 + 0.004
    assert longer.any() and (short[longer] == STOP_REASONS.index("max_length")).all()
    assert torch.equal(short[lengths < 0.1 - 0.004], reason[lengths < 0.1 - 0.004])
    # a start outside the hair (a fraction past its thickness) never grows
    _, start_len, outside = trace_strands(h, roots[:, :3], n_points=5, step=0.004, max_length=0.1,
                                          fractions=torch.full((1, 3), 1.5), reasons=True)
    assert (outside == STOP_REASONS.index("start_outside")).all() and (start_len == 0).all()
