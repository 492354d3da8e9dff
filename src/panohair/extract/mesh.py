"""Marching cubes on SDF grids, in world coordinates, with outward-facing triangles, and the
topology tools that work on its meshes (manifold checks, components, submeshes).

Used for the student's head mesh and, on the synthetic teacher's exact fields, for the true meshes.
Conventions: vertices (V, 3) float32, faces (F, 3) int64 indices into the vertices. Half-edge h
(0 ≤ h < 3F) of face f = h // 3 runs from corner h (vertex faces[f, h % 3]) to the next corner of
the same face; the topology helpers are built on a table of these half-edges grouped by their
undirected edge, so every check is a few sorts and one sparse-graph labelling (no per-vertex or
per-face Python loops: meshes of ~1M faces take a second or so).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as _graph_components
from skimage.measure import marching_cubes as _skimage_marching_cubes

from panohair.errors import InputError


def grid_axis(resolution: int, bound: float) -> np.ndarray:
    """The sample coordinates of one grid axis: ``resolution`` points spanning [-bound, bound]."""
    return np.linspace(-bound, bound, resolution)


def marching_cubes(sdf: np.ndarray, bound: float, level: float = 0.0, close: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of the ``level`` set of an SDF sampled on a cube grid.

    sdf: (R, R, R) with sdf[i, j, k] at (x_i, y_j, z_k), x_i = grid_axis(R, bound)[i]; negative
    inside. close: pad the grid with one layer of outside values so that shapes leaving the grid
    (a neck through the bottom face) are capped and the mesh is closed.
    Returns vertices (V, 3) float32 in world coordinates and faces (F, 3) int64 whose winding makes
    normals point outward (toward increasing SDF).
    """
    r = sdf.shape[0]
    if sdf.shape != (r, r, r):
        raise ValueError(f"sdf grid must be a cube (R, R, R), got {sdf.shape}")
    spacing = 2.0 * bound / (r - 1)
    return marching_cubes_box(sdf, np.full(3, -bound), spacing, level, close)


def marching_cubes_box(field: np.ndarray, origin, spacing: float, level: float = 0.0,
                       close: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """:func:`marching_cubes` on any box grid: field (X, Y, Z) with field[i, j, k] at
    origin + spacing · (i, j, k). Returns vertices (V, 3) float32 world, faces (F, 3) int64 outward."""
    vol = np.asarray(field, np.float32)
    if vol.ndim != 3 or min(vol.shape) < 2:
        raise ValueError(f"field must be a 3-D grid with at least 2 samples per axis, got {vol.shape}")
    on_level = vol == level
    if on_level.any():
        # Samples exactly on the level set (ties of integer distance transforms, clamped fills)
        # make skimage emit zero-area triangles and open edges; nudge them off it.
        vol = np.where(on_level, np.float32(level) + np.float32(1e-6) * np.float32(spacing), vol)
    offset = np.asarray(origin, np.float64).reshape(3)
    if close:
        pad = max(float(np.abs(vol).max()), spacing) + level
        vol = np.pad(vol, 1, constant_values=pad)
        offset = offset - spacing
    if not (vol.min() < level < vol.max()):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    verts, faces = _manifold_marching_cubes(vol, level)
    verts = (verts * spacing + offset).astype(np.float32)
    if signed_volume(verts, faces) < 0:  # make the winding outward whatever skimage chose
        faces = faces[:, ::-1].copy()
    return verts, faces


MANIFOLD_REPAIRS = 8
"""Rounds of :func:`_manifold_marching_cubes`' repair before it gives up (one is the rule)."""


def _overused_edges(faces: np.ndarray, n: int) -> np.ndarray:
    """(K, 2) the undirected edges held by more than two faces, by one sort of the edge keys
    (0.14 s for 500k faces with random indices, against 0.5 s for the full edge table)."""
    start, end = faces.reshape(-1), faces[:, [1, 2, 0]].reshape(-1)
    key = np.sort(np.minimum(start, end) * n + np.maximum(start, end))
    over = unique_integers(key[2:][key[2:] == key[:-2]])
    return np.stack([over // n, over % n], axis=1)


def _manifold_marching_cubes(vol: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    """skimage's (Lewiner) marching cubes on vol (X, Y, Z), vertices in index units, with its
    rare non-manifold edges repaired.

    Two ambiguous cubes that share a face can both emit a triangle edge along the same segment of
    that face, so that four faces meet there (Nielson's remark on the Lewiner cases; seen on one
    standard seed's hair volume at 256³). Each such edge is removed by mirroring, across the
    level, the sample nearest the level among the eight around the edge's midpoint (moving the
    surface there by less than a voxel), and running marching cubes again; vol is not modified.
    """
    work = vol
    for _ in range(MANIFOLD_REPAIRS + 1):
        verts, faces, _, _ = _skimage_marching_cubes(work, level=level, gradient_direction="ascent")
        faces = faces.astype(np.int64)
        bad = _overused_edges(faces, len(verts))
        if len(bad) == 0:
            break
        if work is vol:
            work = vol.copy()
        mid = 0.5 * (verts[bad[:, 0]] + verts[bad[:, 1]])
        corner = np.floor(mid).astype(np.int64)[:, None, :] + np.indices((2, 2, 2)).reshape(3, -1).T[None]
        corner = np.minimum(corner, np.array(work.shape) - 1)
        values = work[corner[..., 0], corner[..., 1], corner[..., 2]]  # (K, 8)
        pick = corner[np.arange(len(bad)), np.abs(values - level).argmin(1)]
        pick = np.unique(pick, axis=0)
        i, j, k = pick.T
        work[i, j, k] = 2 * level - work[i, j, k]
    return verts, faces


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed triangle mesh; positive when the faces wind outward."""
    a, b, c = (verts[faces[:, k]].astype(np.float64) for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def is_watertight(faces: np.ndarray) -> bool:
    """Every edge is shared by exactly two faces, traversed once in each direction (a closed,
    consistently oriented, edge-manifold surface)."""
    if len(faces) == 0:
        return False
    f = np.asarray(faces, np.int64)
    n = int(f.max()) + 1
    start, end = f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)
    # Each directed edge at most once, and the reversed edges the same set: with the keys
    # distinct, that is the two sorted key arrays being equal (sorting, not np.unique's hashing:
    # 1.4 → 0.05 s on a 470k-face hair volume).
    key = np.sort(start * n + end)
    if (key[1:] == key[:-1]).any():
        return False
    return bool(np.array_equal(key, np.sort(end * n + start)))


# ------------------------------------------------------------------------------------------------
# Topology: edges, manifoldness, components, submeshes
# ------------------------------------------------------------------------------------------------


def unique_integers(values: np.ndarray, return_inverse: bool = False):
    """Sorted distinct values of an integer array (flattened), and with ``return_inverse`` the
    index of each input element among them — ``np.unique``'s results, by sorting: numpy 2's
    hash-based ``np.unique`` took 0.6 s on the node keys of a 512³ refinement level (4 s on
    4·10⁶ random keys), a sort well under 0.1 s."""
    a = np.asarray(values).reshape(-1)
    if not return_inverse:
        s = np.sort(a)
        return s[np.concatenate(([True], s[1:] != s[:-1]))] if len(s) else s
    order = np.argsort(a, kind="stable")
    s = a[order]
    first = np.concatenate(([True], s[1:] != s[:-1])) if len(s) else np.zeros(0, bool)
    inverse = np.empty(len(a), np.int64)
    inverse[order] = np.cumsum(first) - 1
    return s[first], inverse


def check_faces(faces: np.ndarray, n_vertices: int | None = None) -> tuple[np.ndarray, int]:
    """faces (F, 3) as int64, and the vertex count (n_vertices, or the largest index + 1).

    Raises InputError unless faces is (F, 3) of non-negative integers below n_vertices.
    """
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"faces must be (F, 3), got shape {f.shape}")
    if len(f) and not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"faces must hold integer vertex indices, got dtype {f.dtype}")
    f = f.astype(np.int64, copy=False)
    if len(f) and f.min() < 0:
        raise InputError("faces hold negative vertex indices")
    top = int(f.max()) + 1 if len(f) else 0
    if n_vertices is None:
        return f, top
    if top > n_vertices:
        raise InputError(f"faces index vertex {top - 1} but n_vertices is {n_vertices}")
    return f, int(n_vertices)


@dataclass
class _EdgeTable:
    """The 3F half-edges of a mesh grouped by undirected edge.

    start (3F,): start vertex of each half-edge (= faces.reshape(-1)). edges (E, 2): (min, max)
    vertex of each undirected edge, sorted. counts (E,): half-edges (faces) per edge.
    pairs (P, 2): half-edge pairs on one edge, consecutive in edge order, so an edge held by k
    faces gives a chain of k − 1 pairs (exactly one pair for an interior manifold edge).
    """

    start: np.ndarray
    edges: np.ndarray
    counts: np.ndarray
    pairs: np.ndarray


def _edge_table(faces: np.ndarray, n: int) -> _EdgeTable:
    start = faces.reshape(-1)
    end = faces[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    key = lo * max(n, 1) + hi  # n ≤ ~3·10⁹ keeps n² inside int64
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    first = np.empty(len(key), bool)
    first[:1] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
    sorted_edge = np.cumsum(first) - 1
    same = ~first[1:]
    pairs = np.stack([order[:-1][same], order[1:][same]], axis=1)
    edges = np.stack([lo[order][first], hi[order][first]], axis=1)
    return _EdgeTable(start, edges, np.bincount(sorted_edge), pairs)


def edge_face_counts(faces: np.ndarray, n_vertices: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The undirected edges of a triangle mesh and how many faces hold each.

    faces: (F, 3) int. Returns edges (E, 2) int64, each row (min vertex, max vertex), sorted
    lexicographically, and counts (E,) int64: 1 on a boundary edge, 2 on an interior manifold
    edge, ≥ 3 on a non-manifold edge.
    """
    f, n = check_faces(faces, n_vertices)
    if len(f) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    t = _edge_table(f, n)
    return t.edges, t.counts


def _face_pairs(faces: np.ndarray, n: int) -> np.ndarray:
    """(P, 2) pairs of faces that share an edge (see _EdgeTable.pairs)."""
    return _edge_table(faces, n).pairs // 3


def face_adjacency(faces: np.ndarray, n_vertices: int | None = None):
    """Symmetric (F, F) scipy CSR matrix of faces sharing an edge, entry = shared edges.

    On a non-manifold edge held by k faces only consecutive faces (in edge order) are linked,
    which keeps connectivity but not every pair.
    """
    f, n = check_faces(faces, n_vertices)
    p = _face_pairs(f, n) if len(f) else np.zeros((0, 2), np.int64)
    rows, cols = np.concatenate([p[:, 0], p[:, 1]]), np.concatenate([p[:, 1], p[:, 0]])
    return coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(f), len(f))).tocsr()


def is_manifold(faces: np.ndarray, n_vertices: int | None = None) -> bool:
    """Whether a triangle mesh is a 2-manifold, possibly with boundary.

    faces: (F, 3) int. True when no face repeats a vertex, every edge is held by at most two
    faces (exactly two everywhere on a closed mesh), and every vertex is regular: the faces
    around it form a single fan, connected through edges at that vertex (a "bowtie" vertex whose
    faces fall into two fans that touch only there is not). Orientation is not checked (see
    :func:`is_watertight`). The empty mesh is manifold.

    Vertex test: the 3F face corners are the graph's nodes; each interior edge (a, b), held by
    faces f and g, links corner a of f with corner a of g and corner b of f with corner b of g.
    A vertex is regular exactly when its corners form one component, so the mesh is manifold
    when the number of components equals the number of vertices in use.
    """
    f, n = check_faces(faces, n_vertices)
    if len(f) == 0:
        return True
    if ((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])).any():
        return False
    t = _edge_table(f, n)
    if (t.counts > 2).any():
        return False
    h1, h2 = t.pairs[:, 0], t.pairs[:, 1]
    nxt1 = h1 - h1 % 3 + (h1 % 3 + 1) % 3  # end corner of half-edge h1
    nxt2 = h2 - h2 % 3 + (h2 % 3 + 1) % 3
    # Same direction (inconsistent winding): start meets start; otherwise start meets end.
    aligned = t.start[h1] == t.start[h2]
    a = np.concatenate([h1, nxt1])
    b = np.concatenate([np.where(aligned, h2, nxt2), np.where(aligned, nxt2, h2)])
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * len(f), 3 * len(f)))
    n_fans, _ = _graph_components(graph, directed=False)
    return int(n_fans) == len(unique_integers(f))


def connected_components(faces: np.ndarray, n_vertices: int | None = None) -> np.ndarray:
    """(F,) int64 component label per face, labels 0 … C − 1, faces connected through shared
    edges (two faces that touch at one vertex only are in different components)."""
    f, _ = check_faces(faces, n_vertices)
    if len(f) == 0:
        return np.zeros(0, np.int64)
    _, labels = _graph_components(face_adjacency(f, n_vertices), directed=False)
    return labels.astype(np.int64)


def face_cross(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float64 (b − a) × (c − a) of each triangle: along its normal (outward for outward
    winding), with length twice its area; vertices (V, 3), faces (F, 3) int."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    a = v[f[:, 0]]
    return np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 area of each triangle; vertices (V, 3), faces (F, 3) int."""
    return 0.5 * np.linalg.norm(face_cross(vertices, faces), axis=1)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) float32 unit face normals (zero for degenerate faces)."""
    n = face_cross(vertices, faces)
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) float32 unit vertex normals, area-weighted over the faces around each vertex."""
    fn = face_cross(vertices, faces).astype(np.float64)
    idx = np.asarray(faces, np.int64).reshape(-1)
    # bincount, not np.add.at: a 512³ head's 3 M corners in a tenth of the time
    vn = np.stack([np.bincount(idx, np.repeat(fn[:, c], 3), minlength=len(vertices)) for c in range(3)], 1)
    return (vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def submesh(vertices: np.ndarray, faces: np.ndarray, face_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces selected by face_mask, with unused vertices dropped and indices renumbered.

    vertices (V, 3), faces (F, 3) int, face_mask (F,) bool. Returns vertices (V', 3) (same
    dtype), faces (F', 3) int64 into them (winding kept) and vertex_index (V',) int64, the old id
    of each new vertex, in increasing order: carry per-vertex data with ``attr[vertex_index]``.
    """
    f, _ = check_faces(faces, len(vertices))
    mask = np.asarray(face_mask)
    if mask.shape != (len(f),) or mask.dtype != bool:
        raise InputError(f"face_mask must be ({len(f)},) bool, got shape {mask.shape} dtype {mask.dtype}")
    kept = f[mask]
    vertex_index, new_faces = unique_integers(kept, return_inverse=True)
    return (np.asarray(vertices)[vertex_index], new_faces.reshape(-1, 3).astype(np.int64),
            vertex_index.astype(np.int64))
