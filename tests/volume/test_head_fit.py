"""The head model fitted to one head's hairline skin and hair shell: an analytic hair cap over a sphere head."""

import numpy as np
import pytest
from _hair_cap import R, T
from _hair_cap import analytic_head as _analytic_head
from _hair_cap import sphere_scalp_mesh
from _hair_cap import head_sdf as _head_sdf

from panohair.errors import InputError
from panohair.volume.head_fit import SNAP_REACH, fit_to_hair_shell, place_head_model, snap_to_surface


@pytest.mark.parametrize("model_radius", [0.18, 0.22])
def test_a_model_of_the_wrong_size_is_stretched_onto_the_true_head(model_radius):
    head = _analytic_head()  # a sphere of radius R under a cap of hair T thick
    fitted, fit = fit_to_hair_shell(sphere_scalp_mesh(model_radius), head)
    np.testing.assert_allclose(fit.axes * model_radius, [R] * 3, atol=0.004)
    assert fit.thickness == pytest.approx(T, abs=0.003)
    np.testing.assert_allclose(fitted.stretch, fit.axes)
    # the stretched model's surface is the true head's sphere
    np.testing.assert_allclose(np.linalg.norm(fitted.vertices, axis=1), R, atol=0.006)


def test_an_anisotropic_model_is_stretched_back_to_the_sphere_axis_by_axis():
    head = _analytic_head()
    wrong = sphere_scalp_mesh(R).stretched((0.9, 1.0, 1.12))  # an ellipsoid head model
    fitted, fit = fit_to_hair_shell(wrong, head)
    np.testing.assert_allclose(fit.axes, [1 / 0.9, 1.0, 1 / 1.12], atol=0.025)
    np.testing.assert_allclose(fitted.stretch, [1.0, 1.0, 1.0], atol=0.025)
    # its SDF moved with its vertices: ≈ 0 on them
    assert np.abs(fitted.head_sdf(fitted.vertices)).max() < 0.002


def test_without_hairline_skin_or_shell_the_universal_fit_stays():
    all_hair = _analytic_head(labels=lambda v: np.ones(len(v), np.float32))
    model = sphere_scalp_mesh(0.18)
    fitted, fit = fit_to_hair_shell(model, all_hair)
    assert fitted is model and fit is None


def test_placing_a_head_model_stretches_then_shrinks_and_refuses_unknown_fits():
    head = _analytic_head()
    small = sphere_scalp_mesh(0.18)
    assert place_head_model(small, head, "universal") is small  # deep enough under the hair: unchanged
    placed = place_head_model(small, head)
    assert placed.stretch[0] == pytest.approx(R / 0.18, abs=0.02) and placed.shrink == 1.0
    with pytest.raises(InputError, match="unknown head fit 'flame'"):
        place_head_model(small, head, "flame")


def _sphere_inside(radius: float):
    return lambda p: (radius - np.linalg.norm(p, axis=1)).astype(np.float32)


def test_points_snap_along_their_normals_to_the_nearest_crossing_within_reach():
    rng = np.random.default_rng(0)
    n = rng.normal(size=(500, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    offset = rng.uniform(-0.9, 0.9, 500) * SNAP_REACH
    offset[:50] = 3 * SNAP_REACH  # out of reach: no crossing, left where they are
    p = (0.1 + offset)[:, None] * n
    moved, found = snap_to_surface(p, n, _sphere_inside(0.1))
    assert not found[:50].any() and found[50:].all()
    np.testing.assert_array_equal(moved[:50], p[:50])
    np.testing.assert_allclose(np.linalg.norm(moved[50:], axis=1), 0.1, atol=1e-6)
    # of two crossings in reach (a shell 4 mm thick, seen from inside it), the nearer one
    shell = lambda q: np.minimum(_sphere_inside(0.104)(q), -_sphere_inside(0.1)(q))
    moved, found = snap_to_surface(0.1035 * n, n, shell)
    assert found.all()
    np.testing.assert_allclose(np.linalg.norm(moved, axis=1), 0.104, atol=1e-6)


def test_the_teacher_fit_reads_through_a_student_that_pulls_hair_toward_the_average():
    """The student's surface of a thin-hair head: the skin 3 mm inside the true head, the hair's
    shell 3 mm outside it (docs/known_limits.md). Fitted on it, the hair reads 6 mm too thick and
    the model sits inside the skull; fitted on the teacher's surface, they come out true."""
    import torch

    from _hair_cap import Y0

    def biased(p):
        r = torch.linalg.vector_norm(p, dim=-1)
        return torch.minimum(r - (R - 0.003), torch.maximum(r - (R + T + 0.003), Y0 - p[..., 1]))

    from panohair.extract.grid import BoxGrid, GridSpec, dense_sdf_grid
    from panohair.extract.head import HeadMesh
    from panohair.extract.mesh import marching_cubes

    spec = GridSpec(128, 0.4)
    grid = dense_sdf_grid(biased, spec)
    v, f = marching_cubes(grid, spec.bound)
    student = HeadMesh(v, f, (v[:, 1] > Y0 + 0.004).astype(np.float32), np.zeros_like(v), BoxGrid.whole(grid, spec))

    def teacher(q):
        with torch.no_grad():
            return -_head_sdf(torch.from_numpy(np.ascontiguousarray(q, np.float32))).numpy()

    model = sphere_scalp_mesh(0.19)
    _, on_student = fit_to_hair_shell(model, student)
    _, on_teacher = fit_to_hair_shell(model, student, surface=teacher)
    assert on_student.thickness == pytest.approx(T + 0.006, abs=0.002)
    assert on_teacher.thickness == pytest.approx(T, abs=0.0015)
    np.testing.assert_allclose(on_teacher.axes * 0.19, [R] * 3, atol=0.002)
    assert np.all(on_student.axes * 0.19 < R - 0.001)
    placed = place_head_model(model, student, "teacher", surface=teacher)
    np.testing.assert_allclose(placed.stretch, on_teacher.axes)
    with pytest.raises(InputError, match="--head-fit teacher needs the teacher's surface"):
        place_head_model(model, student, "teacher")


def test_stretching_keeps_the_sdf_and_vertices_together_and_refuses_bad_factors():
    model = sphere_scalp_mesh(0.2)
    assert model.stretched((1, 1, 1)) is model
    e = model.stretched((0.5, 1.0, 2.0))
    assert e.stretch == (0.5, 1.0, 2.0) and e.stretched((2.0, 1.0, 0.5)).stretch == (1.0, 1.0, 1.0)
    np.testing.assert_allclose(e.vertices, model.vertices * [0.5, 1.0, 2.0], rtol=1e-6, atol=1e-7)
    # sign right everywhere; the distance underestimated by at most max/min of the factors
    p = np.random.default_rng(0).uniform(-0.5, 0.5, (2000, 3)).astype(np.float32)
    inside_true = ((p / [0.1, 0.2, 0.4]) ** 2).sum(1) < 1
    assert np.array_equal(e.head_sdf(p) < 0, inside_true)
    for bad in ((0.0, 1, 1), (1, -1, 1), (1, 1), (1, float("nan"), 1)):
        with pytest.raises(InputError, match="stretch needs three positive factors"):
            model.stretched(bad)


@pytest.fixture(scope="module")
def exact_head():
    """Seed 1003's exact head-and-hair surface at 128³ with the teacher's labels (a head whose
    skull is longer front to back than the template's: the universal fit's scalp lies inside it)."""
    import torch

    from panohair.extract.grid import GridSpec, sparse_sdf_box
    from panohair.extract.head import HeadMesh
    from panohair.extract.mesh import marching_cubes
    from panohair.teachers.synthetic.fields import SyntheticHeads

    heads = SyntheticHeads.from_seed(1003)
    spec = GridSpec(128, 0.75)
    grid, _ = sparse_sdf_box(lambda p: heads.sdf(p), spec)
    v, f = marching_cubes(grid.full(), spec.bound)
    with torch.no_grad():
        lab = heads.hair_label(torch.from_numpy(v)[None])[0].numpy()
    return heads, HeadMesh(v, f, lab, np.zeros_like(v), grid)


def _scalp_error(heads, model) -> float:
    """Mean |true head SDF| at the model's scalp vertices (how far its scalp is from the true one)."""
    import torch

    with torch.no_grad():
        d = heads.head_sdf(torch.from_numpy(model.vertices[model.scalp_vertex_mask])[None])[0]
    return float(d.abs().mean())


def test_on_exact_fields_the_fit_brings_the_scalp_to_the_true_skull(exact_head):
    from panohair.volume.scalp import procedural_scalp

    heads, head = exact_head
    universal = procedural_scalp()
    fitted, fit = fit_to_hair_shell(universal, head)
    before, after = _scalp_error(heads, universal), _scalp_error(heads, fitted)
    assert after < 0.5 * before and after < 0.004, (before, after)
    assert fit.thickness == pytest.approx(float(heads.params.hair_thickness), abs=0.004)


def test_a_flame_model_is_fitted_through_its_own_sdf_like_the_procedural_one(exact_head, tmp_path):
    from volume.test_scalp import _fake_flame

    from panohair.volume.scalp import flame_scalp, procedural_scalp

    _, head = exact_head
    path, _, _ = _fake_flame(tmp_path)  # the procedural template in FLAME's units, voxelised SDF
    _, by_template = fit_to_hair_shell(procedural_scalp(), head)
    _, by_flame = fit_to_hair_shell(flame_scalp(path), head)
    np.testing.assert_allclose(by_flame.axes, by_template.axes, atol=0.015)
    assert by_flame.thickness == pytest.approx(by_template.thickness, abs=0.003)
