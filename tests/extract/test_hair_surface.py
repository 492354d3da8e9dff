"""The hair's outer surface cut from a marching-cubes sphere (radius 0.3, 64³ over [-0.5, 0.5]³)
whose "hair" is the cap y > 0.1, with label speckles that the cleaning steps must remove."""

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as graph_components

from panohair.errors import InputError
from panohair.extract.grid import mesh_topology
from panohair.extract.hair_surface import HairSurface, hair_surface
from panohair.extract.mesh import (
    edge_face_counts,
    face_adjacency,
    face_areas,
    grid_axis,
    is_manifold,
    marching_cubes,
)

R, BOUND, RADIUS, CAP_Y = 64, 0.5, 0.3, 0.1
H = 2 * BOUND / (R - 1)  # voxel size


@pytest.fixture(scope="module")
def sphere():
    ax = grid_axis(R, BOUND)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    return marching_cubes(np.sqrt(x**2 + y**2 + z**2) - RADIUS, BOUND)


def _patches(v, region, n, radius, rng):
    """(V,) bool: vertices within ``radius`` of n random vertices drawn from ``region``."""
    centres = v[rng.choice(np.flatnonzero(region), n, replace=False)]
    return np.linalg.norm(v[:, None] - centres[None], axis=2).min(axis=1) < radius


def _cap_labels(v, seed=0, radius=0.012, n=6):
    """Hair probability 1 on y > CAP_Y, with n flipped patches inside the cap and n outside."""
    rng = np.random.default_rng(seed)
    p = (v[:, 1] > CAP_Y).astype(np.float32)
    p[_patches(v, v[:, 1] > CAP_Y + 0.1, n, radius, rng)] = 0.0
    p[_patches(v, v[:, 1] < CAP_Y - 0.15, n, radius, rng)] = 1.0
    return p


def _orientation(v, seed=1):
    return np.random.default_rng(seed).normal(size=v.shape).astype(np.float32) * 3.0


def _boundary(faces):
    """(boundary edges (B, 2), number of boundary loops)."""
    edges, counts = edge_face_counts(faces)
    b = edges[counts == 1]
    if len(b) == 0:
        return b, 0
    used, e = np.unique(b, return_inverse=True)
    e = e.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(used), len(used)))
    return b, graph_components(graph, directed=False)[0]


def _teeth(faces):
    """Faces with at most one edge-neighbour (single-triangle teeth on the boundary)."""
    degree = np.asarray(face_adjacency(faces).sum(axis=1)).reshape(-1)
    return int((degree <= 1).sum())


def _assert_consistent(hs: HairSurface, v, p, o):
    assert hs.vertices.dtype == np.float32 and hs.faces.dtype == np.int64
    assert hs.orientation.dtype == np.float32 and hs.hair.dtype == np.float32
    assert hs.vertex_index.dtype == np.int64
    np.testing.assert_array_equal(hs.vertices, v[hs.vertex_index])
    np.testing.assert_array_equal(hs.hair, p[hs.vertex_index])
    np.testing.assert_allclose(np.linalg.norm(hs.orientation, axis=1), 1.0, atol=1e-6)
    o_kept = o[hs.vertex_index] / np.linalg.norm(o[hs.vertex_index], axis=1, keepdims=True)
    np.testing.assert_allclose(hs.orientation, o_kept, atol=1e-6)  # direction and sign kept
    assert hs.faces.min() == 0 and hs.faces.max() == len(hs.vertices) - 1


# ------------------------------------------------------------------------------------------------
# The cap
# ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_speckled_cap_gives_one_clean_disk(sphere, seed):
    v, f = sphere
    p, o = _cap_labels(v, seed), _orientation(v)
    raw = hair_surface(v, f, p, o, min_island_share=0, min_hole_share=0, boundary_smoothing=0)
    assert mesh_topology(raw.faces)[1] > 1  # the speckles are really there

    hs = hair_surface(v, f, p, o)
    _assert_consistent(hs, v, p, o)
    assert mesh_topology(hs.faces) == (1, 1)  # one disk: V − E + F = 1, one component
    edges, loops = _boundary(hs.faces)
    assert loops == 1
    assert is_manifold(hs.faces)
    assert np.abs(hs.vertices[edges.reshape(-1), 1] - CAP_Y).max() < 3 * H
    assert hs.vertices[:, 1].min() > CAP_Y - 3 * H  # no island left below the cap
    cap_area = 2 * np.pi * RADIUS * (RADIUS - CAP_Y)
    assert abs(face_areas(hs.vertices, hs.faces).sum() / cap_area - 1) < 0.05


def test_hole_filling_and_island_removal_work_without_smoothing(sphere):
    v, f = sphere
    p, o = _cap_labels(v, seed=3, radius=0.016), _orientation(v)
    hs = hair_surface(v, f, p, o, boundary_smoothing=0)
    assert mesh_topology(hs.faces) == (1, 1) and _boundary(hs.faces)[1] == 1
    assert hs.vertices[:, 1].min() > CAP_Y - 3 * H
    # Speckle-sized holes survive when the hole share is below their area.
    kept = hair_surface(v, f, p, o, boundary_smoothing=0, min_hole_share=0)
    assert _boundary(kept.faces)[1] > 1


def test_large_bald_patch_is_kept(sphere):
    v, f = sphere
    p = (v[:, 1] > CAP_Y).astype(np.float32)
    p[np.linalg.norm(v - [0, RADIUS, 0], axis=1) < 0.08] = 0.0  # area ≈ 0.02 ≫ 0.002 × cap area
    hs = hair_surface(v, f, p, _orientation(v))
    assert mesh_topology(hs.faces) == (0, 1)  # an annulus
    assert _boundary(hs.faces)[1] == 2
    # A bald share threshold above its area fills it.
    filled = hair_surface(v, f, p, _orientation(v), min_hole_share=0.2)
    assert mesh_topology(filled.faces) == (1, 1)


def test_large_island_is_kept_and_min_island_share_drops_it(sphere):
    v, f = sphere
    p = (v[:, 1] > CAP_Y).astype(np.float32)
    p[np.linalg.norm(v - [0, -RADIUS, 0], axis=1) < 0.1] = 1.0  # area ≈ 0.03 ≈ 8 % of the cap
    hs = hair_surface(v, f, p, _orientation(v))
    assert mesh_topology(hs.faces) == (2, 2)
    dropped = hair_surface(v, f, p, _orientation(v), min_island_share=0.2)
    assert mesh_topology(dropped.faces) == (1, 1) and dropped.vertices[:, 1].min() > 0
    # The largest component always stays, whatever the share.
    assert mesh_topology(hair_surface(v, f, p, _orientation(v), min_island_share=1.0).faces) == (1, 1)


def test_boundary_smoothing_removes_teeth(sphere):
    v, f = sphere
    rng = np.random.default_rng(4)
    p = (v[:, 1] > CAP_Y).astype(np.float32)
    band = np.abs(v[:, 1] - CAP_Y) < 1.5 * H
    p[band] = rng.random(band.sum()) < 0.5  # a ragged boundary
    o = _orientation(v)
    jagged = hair_surface(v, f, p, o, boundary_smoothing=0)
    smooth = hair_surface(v, f, p, o, boundary_smoothing=2)
    _assert_consistent(smooth, v, p, o)
    assert _teeth(smooth.faces) <= _teeth(jagged.faces) / 4
    assert len(_boundary(smooth.faces)[0]) < 0.8 * len(_boundary(jagged.faces)[0])
    assert mesh_topology(smooth.faces)[1] == 1
    assert np.abs(smooth.vertices[_boundary(smooth.faces)[0].reshape(-1), 1] - CAP_Y).max() < 3 * H


# ------------------------------------------------------------------------------------------------
# Small meshes, empty results, bad input
# ------------------------------------------------------------------------------------------------

SQUARE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]], np.int64)


def test_faces_are_hair_by_the_mean_of_their_vertices():
    p = np.array([1.0, 1.0, 0.0, 0.0], np.float32)  # face 0: mean 2/3, face 1: mean 1/3
    o = np.array([[2, 0, 0], [0, -3, 0], [0, 0, 1], [1, 1, 0]], np.float32)
    hs = hair_surface(SQUARE_V, SQUARE_F, p, o, min_island_share=0, min_hole_share=0)
    assert hs.faces.tolist() == [[0, 1, 2]] and hs.vertex_index.tolist() == [0, 1, 2]
    np.testing.assert_array_equal(hs.orientation, [[1, 0, 0], [0, -1, 0], [0, 0, 1]])
    np.testing.assert_array_equal(hs.hair, [1, 1, 0])
    assert hair_surface(SQUARE_V, SQUARE_F, p, o, threshold=0.3).faces.shape == (2, 3)
    assert hair_surface(SQUARE_V, SQUARE_F, p, o, threshold=0.7).is_empty


def _assert_empty(hs: HairSurface):
    assert hs.is_empty
    assert hs.vertices.shape == (0, 3) and hs.faces.shape == (0, 3) and hs.orientation.shape == (0, 3)
    assert hs.hair.shape == (0,) and hs.vertex_index.shape == (0,)


def test_bald_head_gives_an_empty_surface(sphere):
    v, f = sphere
    _assert_empty(hair_surface(v, f, np.zeros(len(v), np.float32), _orientation(v)))
    _assert_empty(hair_surface(v[:0], f[:0], np.zeros(0), np.zeros((0, 3))))
    # Zero orientation where there is no hair is harmless.
    p = (v[:, 1] > CAP_Y).astype(np.float32)
    o = _orientation(v)
    o[v[:, 1] < 0] = 0
    assert not hair_surface(v, f, p, o).is_empty


def _bad_inputs():
    v, f = SQUARE_V, SQUARE_F
    p, o = np.full(4, 0.9, np.float32), np.ones((4, 3), np.float32)
    nan_p = p.copy()
    nan_p[1] = np.nan
    inf_o = o.copy()
    inf_o[2, 0] = np.inf
    return {
        "vertices shape": (v[:, :2], f, p, o, {}),
        "faces shape": (v, f.reshape(-1), p, o, {}),
        "face index out of range": (v, f + 1, p, o, {}),
        "float faces": (v, f.astype(np.float32), p, o, {}),
        "prob length": (v, f, p[:3], o, {}),
        "prob above 1": (v, f, p + 0.2, o, {}),
        "prob below 0": (v, f, p - 1.0, o, {}),
        "prob nan": (v, f, nan_p, o, {}),
        "orientation shape": (v, f, p, o[:, :2], {}),
        "orientation inf": (v, f, p, inf_o, {}),
        "zero orientation at hair": (v, f, p, np.zeros((4, 3), np.float32), {}),
        "threshold": (v, f, p, o, {"threshold": 1.5}),
        "island share": (v, f, p, o, {"min_island_share": -0.1}),
        "hole share": (v, f, p, o, {"min_hole_share": float("nan")}),
        "smoothing negative": (v, f, p, o, {"boundary_smoothing": -1}),
        "smoothing float": (v, f, p, o, {"boundary_smoothing": 1.5}),
    }


@pytest.mark.parametrize("case", list(_bad_inputs()))
def test_bad_input_raises_input_error(case):
    v, f, p, o, kw = _bad_inputs()[case]
    with pytest.raises(InputError) as err:
        hair_surface(v, f, p, o, **kw)
    assert "\n" not in str(err.value)
