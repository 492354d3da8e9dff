"""Topology tools of panohair.extract.mesh on marching-cubes meshes of analytic SDFs and on small
hand-made meshes whose answers are known."""

import numpy as np
import pytest

from panohair.errors import InputError
from panohair.extract.grid import mesh_topology
from panohair.extract.mesh import (
    connected_components,
    edge_face_counts,
    face_areas,
    grid_axis,
    is_manifold,
    is_watertight,
    marching_cubes,
    marching_cubes_box,
    signed_volume,
    submesh,
    unique_integers,
    vertex_normals,
)

R, BOUND = 64, 0.5


def _coords():
    ax = grid_axis(R, BOUND)
    return np.meshgrid(ax, ax, ax, indexing="ij")


def _sphere_sdf(c=(0.0, 0.0, 0.0), r=0.3):
    x, y, z = _coords()
    return np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) - r


@pytest.fixture(scope="module")
def sphere():
    return marching_cubes(_sphere_sdf(), BOUND)


@pytest.fixture(scope="module")
def two_spheres():
    sdf = np.minimum(_sphere_sdf((-0.22, 0, 0), 0.15), _sphere_sdf((0.22, 0, 0), 0.15))
    return marching_cubes(sdf, BOUND)


@pytest.fixture(scope="module")
def torus():
    x, y, z = _coords()
    return marching_cubes(np.sqrt((np.sqrt(x**2 + z**2) - 0.25) ** 2 + y**2) - 0.1, BOUND)


# A tetrahedron wound outward, and the same translated, sharing vertex 0 (a closed bowtie).
TETRA = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int64)
TWO_TETRA_AT_A_VERTEX = np.concatenate([TETRA, np.where(TETRA == 0, 0, TETRA + 3)])


# ------------------------------------------------------------------------------------------------
# is_manifold / is_watertight
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["sphere", "two_spheres", "torus"])
def test_marching_cubes_meshes_are_closed_manifolds(name, request):
    v, f = request.getfixturevalue(name)
    assert len(f) > 1000
    assert is_manifold(f) and is_manifold(f, len(v))
    assert is_watertight(f)
    _, counts = edge_face_counts(f)
    assert (counts == 2).all()


def test_euler_characteristics_of_the_analytic_meshes(sphere, two_spheres, torus):
    assert mesh_topology(sphere[1]) == (2, 1)
    assert mesh_topology(two_spheres[1]) == (4, 2)
    assert mesh_topology(torus[1]) == (0, 1)


def test_bowtie_of_two_triangles_is_not_manifold():
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])
    assert not is_manifold(bowtie)
    _, counts = edge_face_counts(bowtie)
    assert (counts == 1).all()  # edge-manifold: only the vertex test catches it


def test_bowtie_of_two_fans_is_not_manifold():
    # Two closed fans (discs) of 4 triangles each around the shared centre vertex 0.
    fan_a = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]]
    fan_b = [[0, 5, 6], [0, 6, 7], [0, 7, 8], [0, 8, 5]]
    assert is_manifold(np.array(fan_a)) and is_manifold(np.array(fan_b))
    assert not is_manifold(np.array(fan_a + fan_b))


def test_three_faces_on_one_edge_are_not_manifold():
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    assert not is_manifold(faces)
    edges, counts = edge_face_counts(faces)
    assert counts[(edges == [0, 1]).all(1)].tolist() == [3]


def test_closed_bowtie_is_watertight_but_not_manifold():
    assert is_manifold(TETRA) and is_watertight(TETRA)
    assert is_watertight(TWO_TETRA_AT_A_VERTEX)  # every edge twice, once each way…
    assert not is_manifold(TWO_TETRA_AT_A_VERTEX)  # …but vertex 0 holds two fans


def test_open_and_inconsistently_wound_meshes():
    square = np.array([[0, 1, 2], [0, 2, 3]])
    assert is_manifold(square) and not is_watertight(square)
    flipped = TETRA.copy()
    flipped[0] = flipped[0, ::-1]
    assert is_manifold(flipped)  # manifoldness ignores orientation…
    assert not is_watertight(flipped)  # …watertightness does not
    assert not is_manifold(np.array([[0, 1, 1]]))  # degenerate face
    assert is_manifold(np.zeros((0, 3), np.int64))


def test_removing_a_face_opens_a_sphere_but_keeps_it_manifold(sphere):
    _, f = sphere
    assert is_manifold(f[1:]) and not is_watertight(f[1:])


def test_is_manifold_checks_its_input():
    with pytest.raises(InputError):
        is_manifold(np.array([[0, 1, 2]]), n_vertices=2)
    with pytest.raises(InputError):
        is_manifold(np.array([0, 1, 2]))


# ------------------------------------------------------------------------------------------------
# connected_components, face_areas, submesh
# ------------------------------------------------------------------------------------------------


def test_two_spheres_have_two_components(two_spheres, sphere):
    v, f = two_spheres
    labels = connected_components(f)
    assert labels.shape == (len(f),) and set(labels.tolist()) == {0, 1}
    centre_x = np.array([v[f[labels == k]].reshape(-1, 3)[:, 0].mean() for k in (0, 1)])
    assert sorted(np.sign(centre_x).tolist()) == [-1, 1]
    assert (connected_components(sphere[1]) == 0).all()


def test_components_connect_through_edges_not_vertices():
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])
    assert len(set(connected_components(bowtie).tolist())) == 2
    assert mesh_topology(bowtie)[1] == 1  # vertex-connected: one
    assert len(connected_components(np.zeros((0, 3), np.int64))) == 0


def test_face_areas_sum_to_the_sphere_area(sphere):
    v, f = sphere
    areas = face_areas(v, f)
    assert areas.shape == (len(f),) and (areas >= 0).all()
    assert abs(areas.sum() / (4 * np.pi * 0.3**2) - 1) < 0.01
    assert abs(signed_volume(v, f) / (4 / 3 * np.pi * 0.3**3) - 1) < 0.01
    unit = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    assert face_areas(unit, np.array([[0, 1, 2]])).tolist() == [0.5]


def test_submesh_reindexes_and_carries_attributes():
    v = np.arange(18, dtype=np.float32).reshape(6, 3)
    f = np.array([[0, 1, 2], [2, 3, 4], [3, 4, 5]])
    attr = np.array([10, 11, 12, 13, 14, 15])
    sv, sf, index = submesh(v, f, np.array([False, True, True]))
    assert index.tolist() == [2, 3, 4, 5] and index.dtype == np.int64
    assert sf.tolist() == [[0, 1, 2], [1, 2, 3]] and sf.dtype == np.int64
    np.testing.assert_array_equal(sv, v[index])
    np.testing.assert_array_equal(sv[sf], v[f[1:]])  # same triangles, same winding
    assert attr[index].tolist() == [12, 13, 14, 15]
    ev, ef, ei = submesh(v, f, np.zeros(3, bool))
    assert ev.shape == (0, 3) and ef.shape == (0, 3) and ei.shape == (0,)
    with pytest.raises(InputError):
        submesh(v, f, np.array([1, 0, 1]))


def test_submesh_of_one_sphere_component(two_spheres):
    v, f = two_spheres
    labels = connected_components(f)
    sv, sf, index = submesh(v, f, labels == 0)
    assert len(sf) == (labels == 0).sum() and len(sv) == len(np.unique(f[labels == 0]))
    assert is_watertight(sf) and is_manifold(sf) and mesh_topology(sf) == (2, 1)
    np.testing.assert_array_equal(sv[sf], v[f[labels == 0]])
    np.testing.assert_array_equal(sv, v[index])


@pytest.mark.parametrize("values", [np.array([5, 3, 5, 9, 3, 3, 0], np.int64), np.zeros(0, np.int64),
                                    np.random.default_rng(1).integers(0, 50, (40, 3))])
def test_unique_integers_matches_numpy_unique(values):
    u = unique_integers(values)
    assert np.array_equal(u, np.unique(values))
    u2, inv = unique_integers(values, return_inverse=True)
    assert np.array_equal(u2, np.unique(values))
    assert inv.shape == (values.size,) and np.array_equal(u2[inv], values.reshape(-1))


def test_a_repeated_face_is_not_watertight():
    assert is_watertight(TETRA) and not is_watertight(np.concatenate([TETRA, TETRA[:1]]))


def test_marching_cubes_repairs_the_non_manifold_edge_of_two_ambiguous_cubes():
    # Two cubes sharing an ambiguous face (the samples of seed 1091's hair volume at 256³, ×10⁵):
    # skimage's Lewiner marching cubes lets four faces meet on one edge there.
    from skimage.measure import marching_cubes as skimage_marching_cubes

    block = np.array([[[-525, -458, -405], [1062, 343, 20]], [[33, 102, 156], [-145, -77, -23]]], np.float32)
    v, f, _, _ = skimage_marching_cubes(block, level=0.0, gradient_direction="ascent")
    assert edge_face_counts(f.astype(np.int64), len(v))[1].max() == 4
    for close in (False, True):
        verts, faces = marching_cubes_box(block, np.zeros(3), 1.0, close=close)
        assert is_manifold(faces, len(verts)) and edge_face_counts(faces, len(verts))[1].max() == 2
        assert is_watertight(faces) == close
        # The repair mirrors one sample across the level: the surface stays inside the block.
        assert len(faces) > 0 and (verts >= -1).all() and (verts <= np.array(block.shape)).all()


def test_vertex_normals_of_a_sphere_point_outward_along_the_radius(sphere):
    v, f = sphere
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip((n * radial).sum(1), -1, 1))).max() < 3.0
    # reversed winding: inward normals
    np.testing.assert_allclose(vertex_normals(v, f[:, ::-1]), -n, atol=1e-6)
