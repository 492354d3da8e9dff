"""Dense and sparse SDF grids: the sparse path must give the dense path's surface.

Measured at R = 128 over [-0.75, 0.75]³ with the defaults (coarse 32 → strides 4, 2, 1;
margin 1), dense/sparse evaluation ratios: 13.2× sphere, 10.4× torus, 13.6× two spheres,
10.6× sphere with a brim, 17.8× cylinder through the top face, 19.6× 3×-steep sphere; in every
case the marching-cubes vertices coincide (max distance 0, 0.013 voxel for the cylinder, whose
capping pad value differs) and Euler characteristic and components are equal.
"""

import math

import numpy as np
import pytest
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from panohair.errors import InputError
from panohair.extract.grid import (
    BoxGrid,
    CountingSDF,
    GridSpec,
    dense_sdf_grid,
    mesh_topology,
    sparse_sdf_box,
    sparse_sdf_grid,
    surface_agreement,
)
from panohair.extract.mesh import grid_axis, marching_cubes

R = 128
BOUND = 0.75
H = 2 * BOUND / (R - 1)


# ------------------------------------------------------------------------------------------------
# Analytic SDFs: points (1, M, 3) → (1, M)
# ------------------------------------------------------------------------------------------------


def sphere(p, c=(0.0, 0.05, -0.02), r=0.33):
    return (p - torch.tensor(c, dtype=p.dtype, device=p.device)).norm(dim=-1) - r


def torus(p, major=0.4, minor=0.12):
    q = torch.stack([p[..., [0, 2]].norm(dim=-1) - major, p[..., 1]], -1)
    return q.norm(dim=-1) - minor


def two_spheres(p):
    return torch.minimum(sphere(p, (-0.35, 0.0, 0.0), 0.25), sphere(p, (0.35, 0.1, 0.0), 0.2))


def box(p, centre, half):
    q = (p - torch.tensor(centre, dtype=p.dtype)).abs() - torch.tensor(half, dtype=p.dtype)
    return q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)


# A thin brim (2.4 voxels thick) centred on fine row j = 90 = 4·22 + 2, half-way between two
# coarse (stride-4) rows: no coarse node lies inside it, so only the |s| < margin·diag test
# can find it away from the sphere.
BRIM_Y = float(grid_axis(R, BOUND)[90])


def sphere_with_brim(p):
    return torch.minimum(sphere(p, (0.0, 0.0, 0.0), 0.35), box(p, (0.0, BRIM_Y, 0.0), (0.3, 1.2 * H, 0.3)))


def cylinder_through_top(p):
    # Vertical cylinder, capped below at y = -0.2, leaving the grid through +y (the padded side).
    radial = p[..., [0, 2]].norm(dim=-1) - 0.15
    return torch.maximum(radial, -0.2 - p[..., 1])


def steep_sphere(p):
    return 3.0 * sphere(p)  # Lipschitz 3: beyond the L ≤ 2·margin guarantee of margin = 1


SHAPES = {  # name: (sdf, expected Euler characteristic, expected components)
    "sphere": (sphere, 2, 1),
    "torus": (torus, 0, 1),
    "two_spheres": (two_spheres, 4, 2),
    "sphere_with_brim": (sphere_with_brim, 2, 1),
    "cylinder_through_top": (cylinder_through_top, 2, 1),
    "steep_sphere": (steep_sphere, 2, 1),
}


# ------------------------------------------------------------------------------------------------
# Independent helpers (not the module's own)
# ------------------------------------------------------------------------------------------------


def euler_and_components(faces):
    v = np.unique(faces)
    e = {tuple(sorted(pair)) for f in faces.tolist() for pair in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    e = np.array(sorted(e))
    n = faces.max() + 1
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    comps, labels = connected_components(adj, directed=False)
    comps = len(np.unique(labels[v]))
    return len(v) - len(e) + len(faces), comps


def max_vertex_distance_voxels(va, vb):
    return max(cKDTree(vb).query(va)[0].max(), cKDTree(va).query(vb)[0].max()) / H


def crossing_nodes(grid):
    """Nodes that are a corner of some fine cell with a sign change (R, R, R) bool."""
    inside = grid < 0
    r = grid.shape[0]
    any_in = np.zeros((r - 1,) * 3, bool)
    all_in = np.ones((r - 1,) * 3, bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                sl = inside[a:r - 1 + a, b:r - 1 + b, c:r - 1 + c]
                any_in |= sl
                all_in &= sl
    cross = any_in & ~all_in
    nodes = np.zeros_like(inside)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                nodes[a:r - 1 + a, b:r - 1 + b, c:r - 1 + c] |= cross
    return nodes


@pytest.fixture(scope="module")
def dense_grids():
    spec = GridSpec(R, BOUND)
    return {name: dense_sdf_grid(fn, spec) for name, (fn, _, _) in SHAPES.items()}


# ------------------------------------------------------------------------------------------------
# GridSpec
# ------------------------------------------------------------------------------------------------


def test_gridspec_defaults_and_spacing():
    spec = GridSpec()
    assert (spec.resolution, spec.bound) == (512, 0.75)
    assert spec.spacing == pytest.approx(1.5 / 511)
    np.testing.assert_array_equal(GridSpec(64, 0.5).axis(), grid_axis(64, 0.5))


@pytest.mark.parametrize("bad", [0, 16, 31, 1025, 4096, -512])
def test_bad_resolution_is_a_one_line_input_error(bad):
    with pytest.raises(InputError) as exc:
        GridSpec(bad)
    assert str(exc.value) == f"resolution {bad} is out of range [32, 1024]"
    assert "\n" not in str(exc.value)


def test_bad_bound_and_types_are_input_errors():
    for bound in (0.0, -0.75, float("nan"), float("inf")):
        with pytest.raises(InputError, match="bound"):
            GridSpec(64, bound)
    with pytest.raises(InputError, match="integer"):
        GridSpec(64.5)
    GridSpec(32), GridSpec(1024)  # the ends of the range are accepted
    with pytest.raises(InputError, match="chunk"):
        dense_sdf_grid(sphere, GridSpec(32), chunk=0)
    with pytest.raises(InputError, match="margin"):
        sparse_sdf_grid(sphere, GridSpec(32), margin=-1)


# ------------------------------------------------------------------------------------------------
# Dense reference
# ------------------------------------------------------------------------------------------------


def test_dense_layout_is_x_y_z_on_grid_axis():
    spec = GridSpec(33, 0.5)
    grid = dense_sdf_grid(lambda p: p[..., 0] + 10 * p[..., 1] + 100 * p[..., 2], spec)
    ax = grid_axis(33, 0.5)
    expect = ax[:, None, None] + 10 * ax[None, :, None] + 100 * ax[None, None, :]
    assert grid.shape == (33, 33, 33) and grid.dtype == np.float32
    np.testing.assert_allclose(grid, expect, atol=1e-4)


def test_chunked_dense_equals_one_shot_and_bounds_batches():
    spec = GridSpec(48, BOUND)
    one = CountingSDF(torus)
    chunked = CountingSDF(torus)
    a = dense_sdf_grid(one, spec, chunk=48**3)
    stats = {}
    b = dense_sdf_grid(chunked, spec, chunk=5000, stats=stats)
    np.testing.assert_array_equal(a, b)
    assert one.calls == 1 and one.evaluations == 48**3
    assert chunked.max_batch <= 5000 and chunked.calls == math.ceil(48**3 / 5000)
    assert chunked.evaluations == stats["evaluations"] == 48**3


def test_sdf_fn_sees_float32_batches_on_the_device_under_no_grad():
    seen = []

    def fn(p):
        seen.append((p.shape[0], p.shape[-1], p.dtype, p.device.type, torch.is_grad_enabled()))
        return sphere(p)

    dense_sdf_grid(fn, GridSpec(32), device="cpu", chunk=10000)
    sparse_sdf_grid(fn, GridSpec(32), coarse=8, device=torch.device("cpu"), chunk=10000)
    assert seen and set(seen) == {(1, 3, torch.float32, "cpu", False)}


def test_bad_sdf_output_shape_is_reported():
    with pytest.raises(ValueError, match=r"\(1, M\)"):
        dense_sdf_grid(lambda p: sphere(p)[0], GridSpec(32))


# ------------------------------------------------------------------------------------------------
# Sparse vs dense
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(SHAPES))
def test_sparse_gives_the_dense_surface(name, dense_grids):
    fn, euler, comps = SHAPES[name]
    dense = dense_grids[name]
    counting = CountingSDF(fn)
    sparse, stats = sparse_sdf_grid(counting, GridSpec(R, BOUND))
    assert sparse.shape == dense.shape and sparse.dtype == np.float32

    # Signs agree on every voxel; values are exact on every corner of a cell the surface crosses.
    assert np.array_equal(sparse < 0, dense < 0)
    near = crossing_nodes(dense)
    assert near.sum() > 1000
    np.testing.assert_array_equal(sparse[near], dense[near])
    # Filled (not evaluated) values stay at least a voxel from zero: anything smaller is exact.
    small = np.abs(sparse) < H
    np.testing.assert_array_equal(sparse[small], dense[small])
    assert not np.array_equal(sparse, dense)  # and it did fill (not a dense grid in disguise)

    # Same triangles, hence the same vertices and topology.
    vd, fd = marching_cubes(dense, BOUND)
    vs, fs = marching_cubes(sparse, BOUND)
    assert len(vd) > 1000
    assert max_vertex_distance_voxels(vd, vs) <= 0.5
    assert euler_and_components(fd) == euler_and_components(fs) == (euler, comps)

    # Cost: the stats count what sdf_fn really saw, and it is a fraction of the dense grid.
    assert stats["evaluations"] == counting.evaluations
    assert stats["evaluations"] == sum(lv["evaluations"] for lv in stats["levels"]) + stats["repair"]["evaluations"]
    assert stats["dense_equivalent"] == R**3
    assert stats["ratio"] == pytest.approx(R**3 / counting.evaluations)
    assert stats["ratio"] > 4, f"{name}: ratio {stats['ratio']:.1f}"
    assert [lv["stride"] for lv in stats["levels"]] == [4, 2, 1]
    assert len(stats["seconds_per_level"]) == 3


def test_margin_is_what_finds_features_between_coarse_nodes(dense_grids):
    """Sign changes alone (margin 0) miss the brim that no coarse node sees; the Lipschitz test
    (margin 1) finds it. (The repair, off here, would also follow the brim out from where it
    meets the sphere: test_repair_recovers_a_steep_feature_the_refinement_missed.)"""
    dense = dense_grids["sphere_with_brim"]
    lost, _ = sparse_sdf_grid(sphere_with_brim, GridSpec(R, BOUND), margin=0.0, repair=False)
    vd, _ = marching_cubes(dense, BOUND)
    vl, _ = marching_cubes(lost, BOUND)
    assert max_vertex_distance_voxels(vd, vl) > 5
    assert not np.array_equal(lost < 0, dense < 0)


def test_margin_zero_fill_still_stays_a_voxel_from_zero(dense_grids):
    """Without the Lipschitz test, unrefined cells touch the surface closely; their fill is
    still clamped to |value| ≥ one voxel (anything smaller is an exact evaluation)."""
    dense = dense_grids["sphere_with_brim"]
    lost, _ = sparse_sdf_grid(sphere_with_brim, GridSpec(R, BOUND), margin=0.0, repair=False)
    small = np.abs(lost) < H
    np.testing.assert_array_equal(lost[small], dense[small])


@pytest.mark.parametrize("margin", [1.0, 0.3])
def test_fills_stay_a_voxel_from_zero_with_or_without_the_clamp(dense_grids, margin):
    """At these margins the fills skip the clamp (_fill_needs_clamp: their corners are far enough
    from zero); every value within a voxel of zero is still an exact evaluation."""
    dense = dense_grids["sphere_with_brim"]
    grid, _ = sparse_sdf_grid(sphere_with_brim, GridSpec(R, BOUND), margin=margin, repair=False)
    small = np.abs(grid) < H
    assert small.any()
    np.testing.assert_array_equal(grid[small], dense[small])


def _blob(lipschitz):
    """A Lipschitz-L blob (radius 0.6 voxel) on the fine node at the centre of a coarse
    (stride-4) cell: the worst case of the nearest-corner bound, corners at L·(2√3 − 0.6)·h."""
    ax = grid_axis(R, BOUND)
    centre = torch.tensor([ax[62], ax[66], ax[70]], dtype=torch.float32)
    return lambda p: lipschitz * ((p - centre).norm(dim=-1) - 0.6 * H)


@pytest.mark.parametrize("lipschitz, margin, found", [(2.0, 1.0, True), (2.0, 0.75, False),
                                                      (1.0, 0.5, True), (1.0, 0.3, False)])
def test_refinement_guarantee_holds_for_lipschitz_up_to_twice_margin(lipschitz, margin, found):
    fn = _blob(lipschitz)
    dense = dense_sdf_grid(fn, GridSpec(R, BOUND))
    assert (dense < 0).sum() == 1  # one inside node: a cube-sized blob in the dense mesh
    sparse, _ = sparse_sdf_grid(fn, GridSpec(R, BOUND), margin=margin)
    assert np.array_equal(sparse < 0, dense < 0) == found
    assert (len(marching_cubes(sparse, BOUND)[0]) > 0) == found


def test_very_steep_sdf_is_caught_by_sign_changes(dense_grids):
    """|∇s| = 20 is far beyond the margin's guarantee; the corner sign-change rule still refines
    every cell the (large, smooth) surface crosses."""
    fn = lambda p: 20.0 * sphere(p)
    dense = dense_sdf_grid(fn, GridSpec(R, BOUND))
    sparse, stats = sparse_sdf_grid(fn, GridSpec(R, BOUND))
    assert np.array_equal(sparse < 0, dense < 0)
    agree = surface_agreement(dense, sparse, BOUND)
    assert agree["max_vertex_distance"] <= 0.5 and agree["same_topology"]
    assert stats["ratio"] > 4


def test_steep_sdf_with_matching_margin(dense_grids):
    """A Lipschitz-3 field is covered by the guarantee once margin ≥ 3/2."""
    dense = dense_grids["steep_sphere"]
    sparse, stats = sparse_sdf_grid(steep_sphere, GridSpec(R, BOUND), margin=1.5)
    assert np.array_equal(sparse < 0, dense < 0)
    agree = surface_agreement(dense, sparse, BOUND)
    assert agree["max_vertex_distance"] <= 0.5 and agree["same_topology"]
    assert stats["ratio"] > 4


def crossing_edge_ends(grid):
    """(R, R, R) bool: both ends of every grid edge across which grid changes sign."""
    inside = grid < 0
    ends = np.zeros_like(inside)
    for d in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[d], b[d] = slice(0, -1), slice(1, None)
        cross = inside[tuple(a)] != inside[tuple(b)]
        ends[tuple(a)] |= cross
        ends[tuple(b)] |= cross
    return ends


def steep_brim(p):
    return 20.0 * sphere_with_brim(p)


def test_repair_recovers_a_steep_feature_the_refinement_missed():
    """|∇s| = 20 and a brim 2.4 voxels thick: the refinement rule misses most of the brim (only
    where it meets the sphere do cells split); the repair follows it from there, edge by edge,
    until the grid is the dense grid's wherever the surface crosses an edge."""
    spec = GridSpec(R, BOUND)
    dense = dense_sdf_grid(steep_brim, spec)
    lost, lost_stats = sparse_sdf_grid(steep_brim, spec, repair=False)
    assert lost_stats["repair"]["evaluations"] == 0
    assert not np.array_equal(lost < 0, dense < 0)
    assert surface_agreement(dense, lost, BOUND)["max_vertex_distance"] > 5

    counting = CountingSDF(steep_brim)
    fixed, stats = sparse_sdf_grid(counting, spec)
    assert np.array_equal(fixed < 0, dense < 0)
    ends = crossing_edge_ends(dense)
    np.testing.assert_array_equal(fixed[ends], dense[ends])
    vd, fd = marching_cubes(dense, BOUND)
    vf, ff = marching_cubes(fixed, BOUND)
    np.testing.assert_array_equal(vd, vf)
    np.testing.assert_array_equal(fd, ff)
    assert stats["repair"]["rounds"] > 5  # it had to walk along the brim
    assert stats["evaluations"] == counting.evaluations == (
        sum(lv["evaluations"] for lv in stats["levels"]) + stats["repair"]["evaluations"])
    assert stats["ratio"] > 4


def test_repair_makes_the_vertices_exact_on_a_steep_wavy_surface():
    """A steep wavy sphere from a stride-16 coarse lattice: signs all right, but a few crossing
    edges end in a fill, which moves their vertices; the repair evaluates those ends."""
    fn = lambda p: 20.0 * wavy_sphere(p)
    spec = GridSpec(R, BOUND)
    dense = dense_sdf_grid(fn, spec)
    ends = crossing_edge_ends(dense)
    lost, _ = sparse_sdf_grid(fn, spec, coarse=8, repair=False)
    assert np.array_equal(lost < 0, dense < 0) and (lost[ends] != dense[ends]).any()
    assert surface_agreement(dense, lost, BOUND)["max_vertex_distance"] > 0.05
    fixed, stats = sparse_sdf_grid(fn, spec, coarse=8)
    np.testing.assert_array_equal(fixed[ends], dense[ends])
    np.testing.assert_array_equal(marching_cubes(fixed, BOUND)[0], marching_cubes(dense, BOUND)[0])
    assert 0 < stats["repair"]["evaluations"] < 100


def test_repair_evaluates_no_point_twice():
    seen = []

    def fn(p):
        seen.append(p[0].clone())
        return steep_brim(p)

    _, stats = sparse_sdf_grid(fn, GridSpec(R, BOUND))
    pts = torch.cat(seen).numpy()
    assert stats["repair"]["evaluations"] > 0
    assert len(pts) == stats["evaluations"] == len(np.unique(pts, axis=0))


def wavy_sphere(p):
    # Lipschitz ≤ 1 + 0.02·25·√3 ≈ 1.9; wiggles (wavelength 21 voxels) that a stride-16 coarse
    # lattice cannot represent, so every level's fill matters.
    w = torch.sin(25 * p[..., 0]) * torch.sin(25 * p[..., 1]) * torch.sin(25 * p[..., 2])
    return sphere(p, r=0.3) + 0.02 * w


def test_deep_hierarchy_on_a_wavy_surface():
    spec = GridSpec(R, BOUND)
    dense = dense_sdf_grid(wavy_sphere, spec)
    counting = CountingSDF(wavy_sphere)
    sparse, stats = sparse_sdf_grid(counting, spec, coarse=8)
    assert [lv["stride"] for lv in stats["levels"]] == [16, 8, 4, 2, 1]
    assert np.array_equal(sparse < 0, dense < 0)
    small = np.abs(sparse) < H
    np.testing.assert_array_equal(sparse[small], dense[small])
    agree = surface_agreement(dense, sparse, BOUND)
    assert agree["max_vertex_distance"] <= 0.5 and agree["same_topology"]
    assert (agree["euler_a"], agree["components_a"]) == (2, 1)
    assert stats["evaluations"] == counting.evaluations and stats["ratio"] > 4


@pytest.mark.parametrize("name", ["sphere", "torus", "two_spheres"])
def test_fill_is_a_close_distance_estimate(name, dense_grids):
    """Each unrefined voxel holds the trilinear fill of the finest unrefined cell around it, so
    on exact distance fields the error is a small fraction of the distance (measured ≤ 0.15·|s|
    + h with a stride-16 coarse lattice; a fill left at a coarser level reaches 1.0·|s|)."""
    fn = SHAPES[name][0]
    dense = dense_grids[name]
    sparse, _ = sparse_sdf_grid(fn, GridSpec(R, BOUND), coarse=8)
    assert (np.abs(sparse - dense) <= 0.5 * np.abs(dense) + H).all()


def test_no_point_is_evaluated_twice():
    seen = []

    def fn(p):
        seen.append(p[0].clone())
        return wavy_sphere(p)

    _, stats = sparse_sdf_grid(fn, GridSpec(R, BOUND), coarse=8)
    pts = torch.cat(seen).numpy()
    assert len(pts) == stats["evaluations"]
    assert len(np.unique(pts, axis=0)) == len(pts)


def test_coarse_stride_one_is_the_dense_grid():
    spec = GridSpec(33, BOUND)
    sparse, stats = sparse_sdf_grid(torus, spec, coarse=64)
    np.testing.assert_array_equal(sparse, dense_sdf_grid(torus, spec))
    assert stats["evaluations"] == 33**3 and [lv["stride"] for lv in stats["levels"]] == [1]


def test_no_surface_costs_only_the_coarse_lattice():
    spec = GridSpec(R, BOUND)
    grid, stats = sparse_sdf_grid(lambda p: p.norm(dim=-1) + 0.5, spec)
    assert (grid > 0).all()
    assert stats["evaluations"] == 33**3
    assert marching_cubes(grid, BOUND)[0].shape == (0, 3)


def test_progress_is_called_per_level():
    calls = []
    sparse_sdf_grid(sphere, GridSpec(64), coarse=16, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, 3), (2, 3), (3, 3)]


# ------------------------------------------------------------------------------------------------
# BoxGrid: the sparse grid kept on its box
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sphere", "two_spheres", "sphere_with_brim"])
def test_box_holds_every_inside_voxel_and_its_crops_are_the_full_grids(name, dense_grids):
    spec = GridSpec(R, BOUND)
    box, stats = sparse_sdf_box(SHAPES[name][0], spec)
    full = box.full()
    assert box.values.shape == tuple(stats["box"]) and box.values.size < R**3
    start, stop = np.asarray(box.start), box.stop
    inside = np.argwhere(full < 0)
    assert len(inside) and (inside >= start).all() and (inside < stop).all()
    # The whole grid, as the sparse path writes it, and its surface is the dense grid's.
    np.testing.assert_array_equal(full, sparse_sdf_grid(SHAPES[name][0], spec)[0])
    np.testing.assert_array_equal(np.sign(full), np.sign(dense_grids[name]))
    rng = np.random.default_rng(0)
    crops = [(start + 2, stop - 3), (start - 5, start + 7), ((0, 0, 0), (9, 11, 13)), ((0, 0, 0), (R, R, R))]
    crops += [tuple(np.sort(rng.integers(0, R + 1, (2, 3)), 0)) for _ in range(20)]
    for lo, hi in crops:
        lo, hi = np.clip(lo, 0, R), np.clip(hi, 0, R)
        if (hi <= lo).any():
            continue
        got = box.crop(lo, hi)
        np.testing.assert_array_equal(got, full[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    assert np.shares_memory(box.crop(start + 1, stop - 1), box.values)
    from scipy import ndimage

    idx = np.concatenate([rng.uniform(-2, R + 1, (500, 3)), rng.uniform(start, stop - 1, (500, 3))])
    expect = ndimage.map_coordinates(full, idx.T, order=1, mode="nearest")
    np.testing.assert_allclose(box.sample(idx), expect, rtol=0, atol=1e-6)
    for point in (start + 1.5, start + np.array([0.25, 3.5, 7.75]), np.array([0.5, 1.25, 2.0])):
        np.testing.assert_allclose(box.sample(point[None]), [expect_at(full, point)], rtol=0, atol=1e-6)


def expect_at(grid, point):
    """Trilinear value of ``grid`` at one fractional index, from its 8 neighbours."""
    i = np.floor(point).astype(int)
    t = point - i
    value = 0.0
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                w = (t[0] if a else 1 - t[0]) * (t[1] if b else 1 - t[1]) * (t[2] if c else 1 - t[2])
                value += w * grid[i[0] + a, i[1] + b, i[2] + c]
    return value


def test_box_grid_rejects_what_is_not_a_box_of_its_grid():
    spec = GridSpec(32, BOUND)
    whole = BoxGrid.whole(np.zeros((32, 32, 32), np.float32), spec)
    np.testing.assert_array_equal(whole.full(), 0)
    with pytest.raises(ValueError, match="32³"):
        BoxGrid.whole(np.zeros((32, 32, 31), np.float32), spec)
    with pytest.raises(ValueError, match="must lie in"):
        BoxGrid(np.zeros((4, 4, 4), np.float32), spec, (30, 0, 0), np.zeros((9, 9, 9), np.float32), 4)
    with pytest.raises(ValueError, match="coarse lattice"):
        BoxGrid(np.zeros((4, 4, 4), np.float32), spec, (0, 0, 0))
    with pytest.raises(ValueError, match="not a box"):
        whole.crop((0, 0, 0), (33, 4, 4))
    with pytest.raises(ValueError, match="not a box"):
        whole.crop((3, 0, 0), (3, 4, 4))


def test_mesh_topology_and_surface_agreement(dense_grids):
    _v, f = marching_cubes(dense_grids["torus"], BOUND)
    assert mesh_topology(f) == euler_and_components(f) == (0, 1)
    a = surface_agreement(dense_grids["sphere"], dense_grids["two_spheres"], BOUND)
    assert not a["same_topology"] and a["components_b"] == 2 and a["max_vertex_distance"] > 10
    same = surface_agreement(dense_grids["torus"], dense_grids["torus"], BOUND)
    assert same["max_vertex_distance"] == 0 and same["same_topology"]
