"""Strand growth on an analytic head: a sphere under a spherical hair cap whose orientation field is
the meridians (down from the crown), so the true strands are known exactly."""

import numpy as np
import pytest
import torch
from _hair_cap import Y0, R, T
from _hair_cap import analytic_head as _analytic_head
from _hair_cap import sphere_scalp as _sphere_scalp
from _hair_cap import sphere_scalp_mesh

from panohair.errors import InputError
from panohair.extract.hair_surface import hair_surface
from panohair.strands import grow
from panohair.strands.fields import GridField, OrientationField, orientation_field
from panohair.strands.grow import RISE_RANGE, grow_strands, hair_thickness, resample_polylines
from panohair.strands.optimize import StrandLossWeights, optimize_strands, orientation_targets, strand_losses
from panohair.strands.roots import sample_roots
from panohair.volume.hair_volume import hair_volume


def meridian(p: np.ndarray) -> np.ndarray:
    """Unit tangent of the meridian through p, pointing away from the crown (+y pole)."""
    p = np.asarray(p, np.float64)
    r2 = (p * p).sum(1, keepdims=True)
    d = np.array([0.0, 1.0, 0.0]) - p[:, 1:2] * p / r2
    return -(d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)).astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    head = _analytic_head(128)
    head.orientation = meridian(head.vertices)
    vol = hair_volume(head, _sphere_scalp())
    surf = hair_surface(head.vertices, head.faces, head.hair, head.orientation)
    field = GridField.from_numpy(vol.field, vol.origin, vol.spacing)
    orient = orientation_field(surf.vertices, surf.orientation, field)
    scalp = sphere_scalp_mesh()
    roots = sample_roots(scalp, field, 1500, seed=0)
    surface = GridField.from_numpy(np.abs(head.sdf.full()), -np.full(3, head.spec.bound), head.spec.spacing)
    strands, lengths, rise = grow_strands(torch.from_numpy(roots.positions), torch.from_numpy(roots.normals),
                                          field, orient, surface)
    return {"field": field, "orient": orient, "roots": roots, "strands": strands, "lengths": lengths,
            "rise": rise, "scalp": scalp, "surface": surface}


def _angles(points: np.ndarray, rise: np.ndarray | None = None) -> np.ndarray:
    """Angles (degrees) between segments and the meridians, past each strand's rise."""
    seg = points[:, 1:] - points[:, :-1]
    mid = 0.5 * (points[:, 1:] + points[:, :-1])
    ok = np.linalg.norm(seg, axis=-1) > 1e-9
    if rise is not None:
        arclength = np.cumsum(np.linalg.norm(seg, axis=-1), axis=1)
        ok &= arclength > rise[:, None] + 1e-4
    s = seg[ok] / np.linalg.norm(seg[ok], axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.abs((s * meridian(mid[ok])).sum(-1)), 0, 1)))


def test_roots_are_on_the_covered_scalp_and_spread_by_area(scene):
    roots = scene["roots"]
    assert len(roots.positions) == 1500
    r = np.linalg.norm(roots.positions, axis=1)
    assert np.abs(r - R).max() < 2e-3  # on the scalp mesh
    assert (roots.positions[:, 1] > Y0 - 0.005).all()  # only under the cap
    # area-uniform: the share above the cap's mid height matches the spherical zone's area share
    y_mid = 0.5 * (Y0 + R)
    share = (roots.positions[:, 1] > y_mid).mean()
    assert share == pytest.approx((R - y_mid) / (R - Y0), abs=0.04)
    np.testing.assert_allclose(np.linalg.norm(roots.normals, axis=1), 1.0, atol=1e-5)


def test_grown_strands_follow_the_field_stay_inside_and_reach_the_cap_edge(scene):
    pts, rise = scene["strands"].numpy(), scene["rise"].numpy()
    assert pts.shape == (1500, 100, 3)
    assert np.median(_angles(pts, rise)) < 5.0 and _angles(pts, rise).mean() < 10.0
    # each rises to a share in RISE_RANGE of the hair's thickness there (as the growth measures it,
    # to a voxel: within one of T), spread over the whole range, then keeps that height
    roots = scene["roots"]
    thick = hair_thickness(scene["field"], torch.from_numpy(roots.positions), torch.from_numpy(roots.normals)).numpy()
    assert np.abs(thick - T).max() <= scene["field"].spacing + 1e-6
    share, (lo, hi) = rise / thick, RISE_RANGE
    assert share.min() >= lo - 1e-5 and share.max() <= hi + 1e-5
    assert share.min() < lo + 0.02 and share.max() > hi - 0.02
    rad = np.linalg.norm(pts.reshape(-1, 3), axis=1)
    assert ((rad > R - 2e-3) & (rad < R + T + 2e-3)).mean() > 0.99
    # a strand runs down its meridian to the cap's lower edge: length r·(θ_edge − θ_root)
    roots = roots.positions
    rr = R + rise  # the strand keeps the height it rose to
    th0 = np.arccos(np.clip(roots[:, 1] / np.linalg.norm(roots, axis=1), -1, 1))
    true = rr * (np.arccos(Y0 / rr) - th0)
    long = true > 0.03
    ratio = scene["lengths"].numpy()[long] / true[long]
    assert np.median(ratio) == pytest.approx(1.0, abs=0.2)


def test_optimisation_lowers_the_loss_and_keeps_roots(scene):
    pts = scene["strands"]
    out, hist = optimize_strands(pts, scene["field"], scene["orient"], scene["surface"], iterations=15)
    assert hist[-1]["loss"] < hist[0]["loss"]
    torch.testing.assert_close(out[:, 0], pts[:, 0])
    rise = scene["rise"].numpy()
    assert _angles(out.numpy(), rise).mean() <= _angles(pts.numpy(), rise).mean() + 0.5


def test_optimisation_in_chunks_is_the_same_optimisation(scene):
    """Strands do not interact and Adam is elementwise: chunks of 7 strands (the last one short)
    give the strands and the loss history of one graph over all of them."""
    pts = scene["strands"][:60]
    one, h1 = optimize_strands(pts, scene["field"], scene["orient"], scene["surface"], iterations=12, chunk=10_000)
    many, h2 = optimize_strands(pts, scene["field"], scene["orient"], scene["surface"], iterations=12, chunk=7)
    torch.testing.assert_close(many, one, rtol=0, atol=1e-6)
    for a, b in zip(h1, h2):
        assert a.keys() == b.keys() and all(abs(a[k] - b[k]) <= 1e-5 * max(abs(a[k]), 1e-3) for k in a)
    assert h1[-1]["loss"] < h1[0]["loss"]
    empty, hist = optimize_strands(pts[:0], scene["field"], scene["orient"], scene["surface"])
    assert empty.shape == (0, *pts.shape[1:]) and hist == []


@pytest.mark.parametrize("margin", [0.0, 0.004])
def test_strand_losses_match_their_dense_formulas(scene, margin):
    """The volume term samples the field with gradients only where it is positive; value and
    gradient must equal relu(G_h + margin)² over every point, and the cosine the normalised one."""
    w = StrandLossWeights(margin=margin)
    pts = scene["strands"][:300].clone()
    pts[:, 1:] += 0.01 * torch.randn(pts[:, 1:].shape, generator=torch.Generator().manual_seed(0))  # some outside
    targets, near = orientation_targets(pts, scene["orient"], scene["surface"], w)
    seg_length = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1).mean(1)

    def dense(p):
        seg = p[:, 1:] - p[:, :-1]
        g = scene["field"](p[:, 1:].reshape(-1, 3))
        cos = torch.nn.functional.cosine_similarity(seg, targets, dim=-1).abs()
        return {"volume": torch.relu(g + margin).pow(2).mean() / scene["field"].spacing ** 2,
                "orientation": ((1 - cos) * near).sum() / near.sum()}

    for name in ("volume", "orientation"):
        a = pts.clone().requires_grad_(True)
        b = pts.clone().requires_grad_(True)
        ours = strand_losses(a, seg_length, scene["field"], targets, near, w)[name]
        ref = dense(b)[name]
        (ga,), (gb,) = torch.autograd.grad(ours, a), torch.autograd.grad(ref, b)
        torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-9)
        torch.testing.assert_close(ga, gb, rtol=1e-4, atol=1e-7)
        assert ga.abs().sum() > 0
    with torch.no_grad():
        assert (scene["field"](pts[:, 1:].reshape(-1, 3)) + margin > 0).float().mean() > 0.05


def test_a_strand_keeping_its_depth_crosses_a_ridge_of_the_distance(monkeypatch):
    """A slab of hair 4 cm thick, lying along x, with a field tilted 8.5° toward its lower face:
    strands started just above its middle plane keep their depth across the ridge of the distance
    to the faces (|∇d| → 0 there) and run the slab's whole length; a Newton step taken on the
    ridge throws them off within a centimetre."""
    h, t = 0.005, 0.02
    ax = [np.arange(-0.25, 0.2501, h), np.arange(-0.05, 0.0501, h), np.arange(-0.05, 0.0501, h)]
    x, y, _ = np.meshgrid(*ax, indexing="ij")
    origin = [a[0] for a in ax]
    volume = GridField.from_numpy(np.maximum(np.abs(y) - t, np.abs(x) - 0.2), origin, h)
    surface = GridField.from_numpy(np.clip(t - np.abs(y), 0, None), origin, h)
    o = np.broadcast_to(np.array([1.0, 0.15, 0.0], np.float32) / np.hypot(1, 0.15), x.shape + (3,))
    orient = OrientationField(torch.from_numpy(o.copy()), torch.tensor(origin, dtype=torch.float32), h)
    n = 32
    roots = torch.zeros(n, 3)
    roots[:, 1], roots[:, 2] = -t, torch.linspace(-0.03, 0.03, n)
    normals = torch.tensor([[0.0, 1.0, 0.0]]).expand(n, 3).contiguous()

    def grow_slab():
        pts, lengths, rise = grow_strands(roots, normals, volume, orient, surface, rise_range=(0.55, 0.55))
        return pts, lengths - rise

    pts, length = grow_slab()  # the growth hint sends them toward −x: 0.2 to the slab's end
    assert (length > 0.19).all() and (pts[:, -1, 0] < -0.19).all()
    along = pts[pts[..., 0] < -0.005]  # past the rise (which goes up at x = 0)
    assert float((surface(along) - (t - 0.002)).abs().max()) < h
    monkeypatch.setattr(grow, "RIDGE_GRADIENT", 0.0)
    assert float(grow_slab()[1].median()) < 0.02


def test_resample_polylines_is_equal_arclength():
    t = torch.linspace(0, 1, 50)
    poly = torch.stack([t, t ** 2, torch.zeros_like(t)], -1)[None]
    out, length = resample_polylines(poly, 20)
    seg = (out[0, 1:] - out[0, :-1]).norm(dim=-1)
    assert float(seg.std() / seg.mean()) < 0.02
    assert float(length) == pytest.approx(1.4789, abs=2e-3)  # ∫ sqrt(1 + 4t²) dt on [0, 1]


def test_bad_root_count_is_refused(scene):
    with pytest.raises(InputError, match="strand count"):
        sample_roots(scene["scalp"], scene["field"], 0)


def test_max_length_caps_the_strands(scene):
    # the cap counts the strand past its rise; strands on the cap here run up to about 0.1
    roots = scene["roots"]
    r, n = torch.from_numpy(roots.positions[:200]), torch.from_numpy(roots.normals[:200])
    _, capped, rise = grow_strands(r, n, scene["field"], scene["orient"], scene["surface"], max_length=0.02)
    _, free, _ = grow_strands(r, n, scene["field"], scene["orient"], scene["surface"])
    past_rise = (capped - rise).numpy()
    assert past_rise.max() <= 0.02 + 2 * 0.002 + 1e-6  # within two steps (the last one, resampled)
    assert (free.numpy() - rise.numpy() > 0.03).mean() > 0.5  # uncapped, most run on


def _first_roots_args(scene, count: int = 300) -> tuple:
    """grow_strands' positional arguments for the scene's first ``count`` roots."""
    roots = scene["roots"]
    r, n = torch.from_numpy(roots.positions[:count]), torch.from_numpy(roots.normals[:count])
    return r, n, scene["field"], scene["orient"], scene["surface"]


def test_max_divert_ends_strands_where_keeping_their_depth_turns_them(scene):
    # On the cap the meridians run along the layers, so keeping a depth hardly turns a step; near
    # the cap's rim the layer bends into the edge. A limit ends strands there (and only shortens:
    # each strand is a prefix of the one grown without it); none at all ends none.
    args = _first_roots_args(scene)
    pts, free, rise = grow_strands(*args)
    same, again, _ = grow_strands(*args, max_divert=None)
    assert torch.equal(pts, same) and torch.equal(free, again)
    _, tight, _ = grow_strands(*args, max_divert=1.0)
    _, loose, _ = grow_strands(*args, max_divert=89.0)
    assert (tight <= free + 1e-5).all() and (loose <= free + 1e-5).all()
    assert (tight < free - 0.01).float().mean() > 0.1  # a 1° limit ends many strands early
    assert (loose < free - 0.01).float().mean() < (tight < free - 0.01).float().mean()


def test_divert_turn_limit_keeps_the_divert_stop_for_strands_that_turn_less(scene):
    # Strands along the cap's meridians turn at about 1/r (r ≈ 0.21: 2.7°/cm). A limit above
    # that leaves the divert stop as it was; one below it lifts the stop from every strand.
    args = _first_roots_args(scene)
    pts, free, _ = grow_strands(*args)
    _, tight, _ = grow_strands(*args, max_divert=1.0)
    _, above, _ = grow_strands(*args, max_divert=1.0, divert_turn_limit=30.0)
    below_pts, below, _ = grow_strands(*args, max_divert=1.0, divert_turn_limit=0.5)
    assert (tight < free - 0.01).float().mean() > 0.1
    assert ((above - tight).abs() < 1e-5).float().mean() > 0.95
    assert torch.equal(below, free) and torch.equal(below_pts, pts)
    seg = (pts[:, 1:] - pts[:, :-1])
    cos = torch.nn.functional.cosine_similarity(seg[:, 1:], seg[:, :-1], dim=-1).clamp(-1, 1)
    rate = torch.rad2deg(torch.acos(cos)).sum(1) / (100 * seg.norm(dim=-1).sum(1))
    assert 0.5 < rate.median() < 30.0  # the strands' own turning lies between the two limits


@pytest.mark.parametrize("max_divert, limit", [(0.0, None), (180.0, None), (None, 35.0), (45.0, 0.0), (45.0, -5.0)])
def test_bad_divert_options_are_refused_in_one_line(scene, max_divert, limit):
    with pytest.raises(InputError) as e:
        grow_strands(*_first_roots_args(scene, 5), max_divert=max_divert, divert_turn_limit=limit)
    assert "\n" not in str(e.value) and ("max divert" in str(e.value) or "divert turn limit" in str(e.value))
