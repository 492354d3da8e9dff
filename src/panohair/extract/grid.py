"""SDF grids for marching cubes: a dense reference path and a sparse coarse-to-fine path.

Both give an (R, R, R) float32 array indexed [x, y, z] with ``grid[i, j, k]`` the SDF at
``(x_i, y_j, z_k)``, ``x_i = grid_axis(R, bound)[i]`` (the layout
:func:`panohair.extract.mesh.marching_cubes` expects). The sparse path also comes as a
:class:`BoxGrid` (:func:`sparse_sdf_box`): only the box of the lattice that can hold the surface
is stored, the rest being the coarse lattice's fill, recomputed on demand (at 512³ on the shipped
student the box of seed 1000 is 225 × 401 × 225 voxels, 15 % of the cube's 512 MiB); the pipeline
keeps that form and never holds the whole cube. ``sdf_fn`` maps points (1, M, 3) float32 (world
coordinates, on ``device``) to SDF values (1, M), negative inside; it is called under
``torch.no_grad()`` on chunks of at most ``chunk`` points, so memory stays bounded whatever R.

Sparse path (:func:`sparse_sdf_box`, :func:`sparse_sdf_grid`)
------------------------------------------------------------
A hierarchy of lattices with strides S, S/2, …, 1 fine voxels (S a power of two chosen from
``coarse``; at R = 512 the default gives 33³ → 65³ → 129³ → 257³ → 513³ lattices). The coarse
lattice is evaluated everywhere. At each level a cell of stride s is *flagged* when

    its 8 corner values change sign (min ≤ 0 ≤ max), or
    min over corners |s(c)| < margin · (cell diagonal = s · h · √3),

and only flagged cells are split into 8 children, whose 19 new lattice nodes are evaluated.
Unflagged cells are filled, on every fine voxel inside them, by trilinear interpolation of their
8 corners with the magnitude clamped to at least one voxel h (their corners share one sign, so the
fill keeps it and marching cubes sees no surface there). At the last level, the 27 fine nodes of
every flagged stride-2 cell are exact SDF values.

Assumption (the refinement rule's guarantee). If the zero level set meets a cell at p, the
nearest corner c* is within half a diagonal of p, so for an SDF with Lipschitz constant L,
|s(c*)| ≤ L · diag / 2. Hence the rule never misses a surface crossing a cell when
L ≤ 2 · margin (default margin = 1: any SDF with |∇s| ≤ 2, which covers true distance fields,
smooth-min unions and students held near |∇s| = 1 by an eikonal loss, with a factor 2 to
spare). Under it, every fine cell that the surface crosses has all 8 corners evaluated exactly
and every other fine voxel keeps the sign of the true SDF, so marching cubes gives the same
triangles as on the dense grid. A steeper field (L > 2·margin) is still refined wherever the coarse corners change sign,
which catches all but features thinner than a coarse cell that no coarse node sees; raise
``margin`` for such fields. The shipped student is such a field (its occupancy term steepens it:
at its surface |∇s| has median 4.0, 95th percentile 18, ``benchmarks/hair_volume.py``); on it
the sparse grid, repaired as below, gives the dense grid's surface (seeds 1000 and 1004 at 512³:
the same vertices, no voxel with a different sign; ``benchmarks/extract_grid.py --shapes trained
--seed S``).

Repair (``repair=True``, the default). Past the assumption a cell beside the surface can stay
unsplit, and its fill then sits at the end of a grid edge the surface crosses (on the shipped
student, 6 of the 267,580 crossing edges of seed 1004 at 512³, moving their vertices by up to
0.4 voxel). After the last level every grid edge across which the grid changes sign is checked
and its filled ends are evaluated; an end whose sign flips exposes its neighbours' edges, which
the next round checks, until no crossing edge has a filled end. Then every marching-cubes
vertex is computed from two exact values, whatever the field's steepness; what no refinement
rule can promise is a feature that no evaluated node sees at all. The check runs on the box of
coarse cells that can hold inside voxels (every crossing edge has an inside end), widened by one
coarse cell (a surface the repair uncovers beyond that stays as the refinement left it): about a
tenth of the grid for a head.

The lattices cover indices 0 … P − 1 with P = S·⌈(R − 1)/S⌉ + 1 ≥ R; nodes past R − 1 (at most
S − 1 layers just outside +bound) are evaluated when a level needs them but never written out.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from panohair.errors import InputError
from panohair.extract.mesh import grid_axis, marching_cubes, unique_integers

__all__ = [
    "BoxGrid",
    "CountingSDF",
    "GridSpec",
    "dense_sdf_grid",
    "mesh_topology",
    "sparse_sdf_box",
    "sparse_sdf_grid",
    "surface_agreement",
]

SDFFn = Callable[[Tensor], Tensor]
Progress = Callable[[int, int], None]

MIN_RESOLUTION, MAX_RESOLUTION = 32, 1024


@dataclass
class GridSpec:
    """A cube grid of ``resolution``³ points spanning [-bound, bound]³ (both ends included).

    resolution: points per axis, in [32, 1024] (default 512, the paper's). bound: half extent in
    world units (default 0.75, the paper's extraction cube). Bad values raise InputError.
    """

    resolution: int = 512
    bound: float = 0.75

    def __post_init__(self) -> None:
        r = self.resolution
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)):
            raise InputError(f"resolution must be an integer, got {r!r}")
        if not MIN_RESOLUTION <= r <= MAX_RESOLUTION:
            raise InputError(f"resolution {r} is out of range [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
        self.resolution = int(r)
        try:
            b = float(self.bound)
        except (TypeError, ValueError):
            raise InputError(f"bound must be a number, got {self.bound!r}") from None
        if not (math.isfinite(b) and b > 0):
            raise InputError(f"bound {self.bound} must be a positive finite number")
        self.bound = b

    @property
    def spacing(self) -> float:
        """Voxel size h = 2·bound / (resolution − 1) in world units."""
        return 2.0 * self.bound / (self.resolution - 1)

    def axis(self) -> np.ndarray:
        """(R,) float64 sample coordinates of one axis (:func:`grid_axis`)."""
        return grid_axis(self.resolution, self.bound)


@dataclass
class BoxGrid:
    """An SDF grid over ``spec`` held on a box of its lattice, the rest known from a coarse lattice.

    values (X, Y, Z) float32: the grid at fine indices start + (i, j, k). Off the box the grid is
    the trilinear fill of ``coarse`` (n, n, n), node a ↦ fine index a·stride, clamped to |v| ≥ h
    when ``clamp`` (what the sparse path leaves there); coarse None: the box is the whole grid.
    Consumers read crops (:meth:`crop`, :meth:`sample`), which are the whole grid's to the bit.
    """

    values: np.ndarray
    spec: GridSpec
    start: tuple[int, int, int] = (0, 0, 0)
    coarse: np.ndarray | None = None
    stride: int = 1
    clamp: bool = False

    def __post_init__(self) -> None:
        r = self.spec.resolution
        lo, hi = np.asarray(self.start), np.asarray(self.start) + np.asarray(self.values.shape)
        if self.values.ndim != 3 or (lo < 0).any() or (hi > r).any():
            raise ValueError(f"a box grid's values {self.values.shape} at {tuple(self.start)} must lie in the {r}³ grid")
        if self.coarse is None and ((lo != 0).any() or (hi != r).any()):
            raise ValueError("a box grid smaller than the whole grid needs its coarse lattice")

    @classmethod
    def whole(cls, grid: np.ndarray, spec: GridSpec) -> BoxGrid:
        """A full (R, R, R) grid as a box grid (the box is everything)."""
        r = spec.resolution
        if grid.shape != (r, r, r):
            raise ValueError(f"a whole grid over a {r}³ spec is ({r}, {r}, {r}), got {grid.shape}")
        return cls(grid, spec)

    @property
    def stop(self) -> np.ndarray:
        """(3,) int64 the fine index one past the box's last voxel."""
        return np.asarray(self.start, np.int64) + np.asarray(self.values.shape)

    def crop(self, lo, hi) -> np.ndarray:
        """The grid on fine indices [lo, hi) (each (3,), 0 ≤ lo < hi ≤ R): a view of the values
        when the crop lies in the box, else a new array with the coarse fill off the box."""
        lo, hi = np.asarray(lo, np.int64), np.asarray(hi, np.int64)
        start, stop = np.asarray(self.start, np.int64), self.stop
        if (lo < 0).any() or (hi > self.spec.resolution).any() or (hi <= lo).any():
            raise ValueError(f"crop [{lo.tolist()}, {hi.tolist()}) is not a box in the {self.spec.resolution}³ grid")
        if (lo >= start).all() and (hi <= stop).all():
            a, b = lo - start, hi - start
            return self.values[a[0]:b[0], a[1]:b[1], a[2]:b[2]]
        out = np.empty(tuple(hi - lo), np.float32)
        _fill_coarse(out, self.coarse, self.stride, self.spec.spacing, self.clamp, start=lo)
        a, b = np.maximum(lo, start), np.minimum(hi, stop)
        if (b > a).all():
            out[tuple(slice(i, j) for i, j in zip(a - lo, b - lo))] = \
                self.values[tuple(slice(i, j) for i, j in zip(a - start, b - start))]
        return out

    def full(self) -> np.ndarray:
        """The whole (R, R, R) grid (the values themselves when the box is the whole grid)."""
        r = self.spec.resolution
        return self.crop((0, 0, 0), (r, r, r))

    def sample(self, idx: np.ndarray) -> np.ndarray:
        """Trilinear values (M,) float32 at fractional fine indices idx (M, 3), clamped to the
        grid's faces (``map_coordinates(order=1, mode="nearest")`` on the whole grid)."""
        from scipy import ndimage

        idx = np.asarray(idx, np.float64)
        if len(idx) == 0:
            return np.zeros(0, np.float32)
        r = self.spec.resolution
        lo = np.clip(np.floor(idx.min(0)).astype(np.int64), 0, r - 1)
        hi = np.clip(np.floor(idx.max(0)).astype(np.int64) + 2, 1, r)
        lo = np.minimum(lo, hi - 1)
        sub = self.crop(lo, hi)
        return ndimage.map_coordinates(sub, (idx - lo).T, order=1, mode="nearest").astype(np.float32)


class CountingSDF:
    """Wraps an ``sdf_fn`` and counts the points it is asked for.

    ``evaluations``: total points (sum of M); ``calls``: number of calls; ``max_batch``: the
    largest M seen. Calling it forwards points (1, M, 3) to the wrapped function unchanged.
    """

    def __init__(self, sdf_fn: SDFFn):
        self.sdf_fn = sdf_fn
        self.evaluations = 0
        self.calls = 0
        self.max_batch = 0

    def __call__(self, points: Tensor) -> Tensor:
        m = int(points.shape[-2])
        self.evaluations += m
        self.calls += 1
        self.max_batch = max(self.max_batch, m)
        return self.sdf_fn(points)


# ------------------------------------------------------------------------------------------------
# Evaluation of lattice nodes, chunked, from flat indices
# ------------------------------------------------------------------------------------------------


def _axis_table(spec: GridSpec, length: int, device: torch.device) -> Tensor:
    """(length,) float32 coordinates of fine indices 0 … length − 1 on ``device``: exactly
    ``grid_axis`` for the first R, continuing with the same spacing beyond +bound."""
    r = spec.resolution
    ax = np.empty(length, np.float64)
    ax[:r] = spec.axis()
    if length > r:
        ax[r:] = -spec.bound + np.arange(r, length) * spec.spacing
    return torch.as_tensor(ax, dtype=torch.float32, device=device)


def _check_chunk(chunk: int) -> int:
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise InputError(f"chunk must be a positive integer, got {chunk!r}")
    return int(chunk)


def _call(sdf_fn: SDFFn, points: Tensor) -> np.ndarray:
    """sdf_fn on points (1, M, 3) → (M,) float32 numpy."""
    s = sdf_fn(points)
    m = points.shape[1]
    if not isinstance(s, Tensor) or tuple(s.shape) != (1, m):
        shape = tuple(s.shape) if isinstance(s, Tensor) else type(s).__name__
        raise ValueError(f"sdf_fn must map points (1, M, 3) to (1, M); got {shape} for M={m}")
    return s.detach().reshape(m).to(device="cpu", dtype=torch.float32).numpy()


def _eval_flat(sdf_fn: SDFFn, flat: Tensor, base: int, axis: Tensor) -> np.ndarray:
    """SDF at the lattice nodes whose flat C-order indices over a base³ lattice are ``flat``
    (M,) int64 (on axis.device), with axis (base,) the node coordinates. Returns (M,) float32."""
    i = torch.div(flat, base * base, rounding_mode="floor")
    rem = flat - i * (base * base)
    j = torch.div(rem, base, rounding_mode="floor")
    k = rem - j * base
    pts = torch.stack([axis[i], axis[j], axis[k]], dim=-1)[None]  # (1, M, 3)
    return _call(sdf_fn, pts)


def _eval_lattice(sdf_fn: SDFFn, axis: Tensor, chunk: int, progress: Progress | None = None) -> np.ndarray:
    """Every node of the n³ lattice with per-axis coordinates axis (n,): (n, n, n) float32."""
    n = int(axis.shape[0])
    total = n**3
    out = np.empty(total, np.float32)
    for start in range(0, total, chunk):
        stop = min(start + chunk, total)
        flat = torch.arange(start, stop, dtype=torch.int64, device=axis.device)
        out[start:stop] = _eval_flat(sdf_fn, flat, n, axis)
        if progress is not None:
            progress(stop, total)
    return out.reshape(n, n, n)


def _eval_keys(sdf_fn: SDFFn, keys: np.ndarray, base: int, axis: Tensor, chunk: int) -> np.ndarray:
    """SDF at fine nodes with flat indices ``keys`` (M,) int64 over the base³ padded lattice."""
    out = np.empty(len(keys), np.float32)
    for start in range(0, len(keys), chunk):
        stop = min(start + chunk, len(keys))
        flat = torch.from_numpy(keys[start:stop]).to(axis.device)
        out[start:stop] = _eval_flat(sdf_fn, flat, base, axis)
    return out


def _resolve_device(device) -> torch.device:
    return torch.device("cpu") if device is None else torch.device(device)


# ------------------------------------------------------------------------------------------------
# Dense reference
# ------------------------------------------------------------------------------------------------


def dense_sdf_grid(
    sdf_fn: SDFFn,
    spec: GridSpec | None = None,
    device=None,
    chunk: int = 2**20,
    progress: Progress | None = None,
    stats: dict | None = None,
) -> np.ndarray:
    """The SDF on every point of the grid (the reference path).

    sdf_fn: points (1, M, 3) float32 on ``device`` → (1, M); called with M ≤ ``chunk`` (the
    chunk's coordinates are built from flat indices, so at most ``chunk`` points exist at once).
    spec: the grid (default GridSpec(): 512³ over [-0.75, 0.75]³). device: where points are
    made (default CPU; pass the model's device). progress: called as progress(done, R³) after
    each chunk. stats: if a dict is given, it receives evaluations (= R³), dense_equivalent,
    ratio (= 1) and seconds.
    Returns (R, R, R) float32 indexed [x, y, z].
    """
    spec = GridSpec() if spec is None else spec
    chunk = _check_chunk(chunk)
    dev = _resolve_device(device)
    t0 = time.perf_counter()
    with torch.no_grad():
        axis = _axis_table(spec, spec.resolution, dev)
        grid = _eval_lattice(sdf_fn, axis, chunk, progress)
    if stats is not None:
        n = spec.resolution**3
        stats.update(evaluations=n, dense_equivalent=n, ratio=1.0, seconds=time.perf_counter() - t0)
    return grid


# ------------------------------------------------------------------------------------------------
# Sparse coarse-to-fine
# ------------------------------------------------------------------------------------------------

# Offsets, in units of the child stride, of the 27 nodes of a cell split in 8 (C order over a,b,d).
_OFF27 = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(27, 3).astype(np.int64)
# Corner offsets of a unit cell (C order), also the 8 children's positions inside their parent.
_OFF8 = np.stack(np.meshgrid(*[np.arange(2)] * 3, indexing="ij"), -1).reshape(8, 3).astype(np.int64)
_OFF6 = np.concatenate([np.eye(3, dtype=np.int64), -np.eye(3, dtype=np.int64)])  # edge neighbours
# _CHILD[c, k]: index into the 27 nodes of corner k of child c.
_CHILD = np.array([[int(np.dot(c + k, (9, 3, 1))) for k in _OFF8] for c in _OFF8], np.int64)


def _flag(corners: np.ndarray, threshold: float) -> np.ndarray:
    """Cells that may hold the zero level set. corners (..., 8) → (...) bool: a sign change
    (min ≤ 0 ≤ max), min |corner| < threshold, or a non-finite corner."""
    mn, mx = corners.min(-1), corners.max(-1)
    near = np.abs(corners).min(-1) < threshold
    return ((mn <= 0) & (mx >= 0)) | near | ~np.isfinite(corners).all(-1)


def _clamp_away(v: np.ndarray, h: float) -> np.ndarray:
    """v with |v| ≥ h and its sign kept, in place. (Only fills of cells whose corners share one
    strict sign keep their values, and their trilinear fill never produces a signed zero.)"""
    a = np.abs(v)
    np.maximum(a, h, out=a)
    np.copysign(a, v, out=v)
    return v


def _choose_stride(resolution: int, coarse: int) -> int:
    """Power-of-two coarse stride S with (R − 1)/S ≤ coarse cells per axis (S ≥ 1)."""
    cells = (resolution - 1) / max(int(coarse), 1)
    return 1 if cells <= 1 else 2 ** math.ceil(math.log2(cells) - 1e-9)


def _fill_needs_clamp(margin: float, stride: int) -> bool:
    """Whether the fill of unflagged cells of ``stride`` needs :func:`_clamp_away`. Their corners
    share one strict sign with |s| ≥ margin · stride · h · √3 (the flag rule), and a trilinear fill
    is a convex combination of them, so the clamp changes none of their voxels once that bound is
    clear of h (1.5 h: float rounding stays far from it). The fills of flagged cells can come
    closer to zero, but finer levels overwrite every voxel of a flagged cell. So at the default
    margin no fill needs it, and skipping it leaves the grid bit-for-bit the same."""
    return margin * stride * math.sqrt(3.0) < 1.5


def _fill_coarse(out: np.ndarray, coarse: np.ndarray, stride: int, h: float, clamp: bool = True,
                 start=(0, 0, 0)) -> None:
    """Write into out (X, Y, Z), the fine indices start + (i, j, k), the trilinear upsampling of
    the coarse lattice (n, n, n), node a·stride ↦ fine index, clamped to |v| ≥ h when ``clamp``
    (see :func:`_fill_needs_clamp`). Separable (z, then y, then one x row at a time) over the
    coarse nodes the box reads, so temporaries stay at (nodes across x, Y, Z); every voxel gets
    the value the fill of the whole grid gives it, to the bit."""
    n = coarse.shape[0]
    ks, ts = [], []
    for a in range(3):
        i = int(start[a]) + np.arange(out.shape[a])
        k = np.minimum(i // stride, n - 2)
        ks.append(k)
        ts.append(((i - k * stride) / stride).astype(np.float32))
    (kx, ky, kz), (tx, ty, tz) = ks, ts
    x0, y0 = int(kx[0]), int(ky[0])
    sub = coarse[x0:int(kx[-1]) + 2, y0:int(ky[-1]) + 2]
    ky = ky - y0
    cz = sub[:, :, kz] * (1 - tz) + sub[:, :, kz + 1] * tz  # (nx, ny, Z)
    cy = cz[:, ky, :] * (1 - ty)[None, :, None] + cz[:, ky + 1, :] * ty[None, :, None]  # (nx, Y, Z)
    del cz
    cyt, o = torch.from_numpy(np.ascontiguousarray(cy, np.float32)), torch.from_numpy(out)
    for x in range(out.shape[0]):
        row = o[x]
        torch.lerp(cyt[kx[x] - x0], cyt[kx[x] - x0 + 1], float(tx[x]), out=row)
        if clamp:
            torch.copysign(row.abs().clamp_min_(h), row, out=row)


def _write(out: np.ndarray, ijk: np.ndarray, values: np.ndarray) -> None:
    """out[ijk] = values for indices ijk (M, 3) into out (others dropped)."""
    inside = ((ijk >= 0) & (ijk < np.array(out.shape))).all(-1)
    ijk, values = ijk[inside], values[inside]
    out[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = values


def _fill_cells(out: np.ndarray, mins: np.ndarray, corners: np.ndarray, stride: int, h: float,
                nodes_per_block: int = 2**18, clamp: bool = True) -> None:
    """Trilinear fill of unrefined cells: mins (K, 3) the index into out of each cell's min corner
    (≥ 0), corners (K, 8) their corner values (C order), stride the cell size in voxels; clamped
    to |v| ≥ h when ``clamp``. Voxels past out's far faces are dropped."""
    fix = (lambda v: _clamp_away(v, h)) if clamp else (lambda v: v)
    w1 = np.arange(stride + 1, dtype=np.float32) / stride
    w = np.stack([1 - w1, w1], -1)  # (stride+1, 2)
    m = stride + 1
    weights = np.einsum("ap,bq,cr->abcpqr", w, w, w).reshape(m**3, 8)
    block = max(1, nodes_per_block // m**3)
    rx, ry, rz = out.shape
    if stride >= 4:  # big cells: one slice assignment per cell beats scattered writes
        for a in range(0, len(mins), block):
            vals = fix(corners[a:a + block] @ weights.T).reshape(-1, m, m, m)
            for (x, y, z), v in zip(mins[a:a + block].tolist(), vals):
                out[x:x + m, y:y + m, z:z + m] = v[:rx - x, :ry - y, :rz - z]
        return
    local = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
    for a in range(0, len(mins), block):
        vals = corners[a:a + block] @ weights.T  # (k, m³)
        ijk = mins[a:a + block, None, :] + local[None]
        _write(out, ijk.reshape(-1, 3), fix(vals.reshape(-1)))


def sparse_sdf_grid(sdf_fn: SDFFn, spec: GridSpec | None = None, **options) -> tuple[np.ndarray, dict]:
    """The SDF grid by coarse-to-fine refinement near the zero level set (module docstring), as
    one (R, R, R) array: :func:`sparse_sdf_box`'s grid written out in full (its options, by
    keyword, and its stats)."""
    grid, stats = sparse_sdf_box(sdf_fn, spec, **options)
    return grid.full(), stats


def sparse_sdf_box(
    sdf_fn: SDFFn,
    spec: GridSpec | None = None,
    coarse: int = 32,
    margin: float = 1.0,
    device=None,
    chunk: int = 2**20,
    progress: Progress | None = None,
    repair: bool = True,
) -> tuple[BoxGrid, dict]:
    """The SDF grid by coarse-to-fine refinement near the zero level set (module docstring), kept
    on the box that can hold the surface.

    sdf_fn, spec, device, chunk: as in :func:`dense_sdf_grid`. coarse: cells per axis of the
    coarsest lattice, at most (the stride is the smallest power of two S with (R − 1)/S ≤ coarse;
    S = 1 evaluates everything). margin: refine cells whose smallest corner |s| is below
    margin × their diagonal; exact (same surface as dense) for SDFs with Lipschitz constant
    ≤ 2·margin; cells whose corners change sign are always refined. progress: called as
    progress(levels done, levels in all) after each level. repair: run the crossing-edge repair
    (module docstring) after the last level.

    Returns (grid, stats). grid: a :class:`BoxGrid` whose box is the coarse cells that are
    flagged or have an inside corner, widened by one coarse cell (every voxel a finer level or
    the repair writes, every inside voxel and its neighbours; about a sixth of the cube for a
    head); off it the grid is the coarse lattice's fill. Its values are exact on every fine cell
    the surface crosses, elsewhere sign-correct with |value| ≥ one voxel (under the refinement
    rule's assumption; with ``repair``, for any field, both ends of every grid edge across which
    the grid changes sign are exact). stats: a dict with evaluations (sdf_fn points, the
    repair's included), dense_equivalent (R³), ratio (dense/evaluations), seconds (total),
    seconds_per_level (list), levels (per level: stride, lattice, evaluations, cells_refined,
    seconds), repair (rounds, evaluations, seconds; zeros without it) and box (its shape).
    """
    spec = GridSpec() if spec is None else spec
    chunk = _check_chunk(chunk)
    if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0):
        raise InputError(f"margin must be a non-negative number, got {margin!r}")
    if isinstance(coarse, bool) or not isinstance(coarse, (int, np.integer)) or coarse < 1:
        raise InputError(f"coarse must be a positive integer, got {coarse!r}")
    dev = _resolve_device(device)
    r, h = spec.resolution, spec.spacing
    stride = _choose_stride(r, coarse)
    n = -(-(r - 1) // stride) + 1  # coarse nodes per axis
    p = (n - 1) * stride + 1  # padded fine lattice, ≥ R
    n_levels = round(math.log2(stride)) + 1
    levels: list[dict] = []
    t_all = time.perf_counter()

    with torch.no_grad():
        axis = _axis_table(spec, p, dev)

        # Level 0: the whole coarse lattice.
        t0 = time.perf_counter()
        cvals = _eval_lattice(sdf_fn, axis[::stride].contiguous(), chunk)
        evaluations = n**3
        exact = None  # which voxels of the box hold evaluated values (for the repair)
        if stride == 1:
            grid = BoxGrid.whole(np.ascontiguousarray(cvals[:r, :r, :r]), spec)
            cells = np.zeros((0, 3), np.int64)
        else:
            corners = np.stack([cvals[a:n - 1 + a, b:n - 1 + b, c:n - 1 + c] for a, b, c in _OFF8], -1)
            flagged = _flag(corners, margin * stride * h * math.sqrt(3.0))
            cells = np.argwhere(flagged).astype(np.int64) * stride  # (K, 3) fine min corners
            # An unflagged coarse cell keeps its corners' one sign, so inside voxels lie in flagged
            # cells or in cells with a negative corner; the box is theirs, widened by a coarse
            # cell so that the outer ends of edges leaving it, and the surface the repair
            # uncovers there, are in it too.
            maybe = np.argwhere(flagged | (corners.min(-1) < 0))
            lo, hi = np.zeros(3, np.int64), np.full(3, r, np.int64)
            if len(maybe):
                lo = np.maximum(maybe.min(0) - 1, 0) * stride  # on the coarse lattice
                hi = np.minimum((maybe.max(0) + 2) * stride + 1, r)
            clamp = _fill_needs_clamp(margin, stride)
            values = np.empty(tuple(hi - lo), np.float32)
            _fill_coarse(values, cvals, stride, h, clamp, start=lo)
            grid = BoxGrid(values, spec, tuple(int(v) for v in lo), cvals, stride, clamp)
            if len(maybe) and repair:
                # The coarse nodes now, each level's new nodes as they come (the repair
                # evaluates only the others).
                exact = np.zeros(values.shape, bool)
                exact[::stride, ::stride, ::stride] = True
        out, lo = grid.values, np.asarray(grid.start, np.int64)
        lattice = np.stack(np.meshgrid(*[np.arange(n, dtype=np.int64) * stride] * 3, indexing="ij"), -1)
        prev_keys = ((lattice[..., 0] * p + lattice[..., 1]) * p + lattice[..., 2]).reshape(-1)
        prev_vals = cvals.reshape(-1)
        del lattice
        levels.append({"stride": stride, "lattice": n, "evaluations": n**3, "cells_refined": len(cells),
                       "seconds": time.perf_counter() - t0})
        if progress is not None:
            progress(1, n_levels)

        # Levels 1 …: split the refined cells of stride s into children of stride c = s/2.
        s = stride
        while s >= 2:
            c = s // 2
            t0 = time.perf_counter()
            k = len(cells)
            new = 0
            if k:
                # Flat keys are linear in the indices: key(cell + offset) = key(cell) + key(offset).
                base = (cells[:, 0] * p + cells[:, 1]) * p + cells[:, 2]
                off = c * ((_OFF27[:, 0] * p + _OFF27[:, 1]) * p + _OFF27[:, 2])
                keys = (base[:, None] + off[None]).reshape(-1)
                del base
                if c == 1:  # the last level needs no per-cell view of the nodes
                    ukeys, inv = unique_integers(keys), None
                else:
                    ukeys, inv = unique_integers(keys, return_inverse=True)
                del keys
                ui = np.stack([ukeys // (p * p), (ukeys // p) % p, ukeys % p], -1)
                known = (ui % s == 0).all(-1)  # on the parent lattice: corners of parent cells
                uvals = np.empty(len(ukeys), np.float32)
                pos = np.searchsorted(prev_keys, ukeys[known])
                if not np.array_equal(prev_keys[np.minimum(pos, len(prev_keys) - 1)], ukeys[known]):
                    raise AssertionError("sparse_sdf_grid: a parent corner is missing (internal error)")
                uvals[known] = prev_vals[pos]
                new = int((~known).sum())
                uvals[~known] = _eval_keys(sdf_fn, ukeys[~known], p, axis, chunk)
                evaluations += new
                if exact is not None:
                    mark = ui[~known] - lo
                    mark = mark[((mark >= 0) & (mark < exact.shape)).all(-1)]
                    exact[mark[:, 0], mark[:, 1], mark[:, 2]] = True
                if c == 1:
                    # Last level: every node of every refined stride-2 cell is exact.
                    _write(out, ui - lo, uvals)
                    cells = np.zeros((0, 3), np.int64)
                else:
                    v27 = uvals[inv.reshape(k, 27)]
                    ccorners = v27[:, _CHILD]  # (K, 8 children, 8 corners)
                    cmins = cells[:, None, :] + c * _OFF8[None]  # (K, 8, 3)
                    cflag = _flag(ccorners, margin * c * h * math.sqrt(3.0))
                    _fill_cells(out, cmins[~cflag] - lo, ccorners[~cflag], c, h, clamp=_fill_needs_clamp(margin, c))
                    cells = cmins[cflag]
                    prev_keys, prev_vals = ukeys, uvals
            levels.append({"stride": c, "lattice": (n - 1) * (stride // c) + 1, "evaluations": new,
                           "cells_refined": len(cells), "seconds": time.perf_counter() - t0})
            if progress is not None:
                progress(len(levels), n_levels)
            s = c

        t0 = time.perf_counter()
        fixed = {"rounds": 0, "evaluations": 0}
        if exact is not None:
            fixed = _repair_crossings(out, lo, exact, p, sdf_fn, axis, chunk)
            evaluations += fixed["evaluations"]
        fixed["seconds"] = time.perf_counter() - t0

    dense = r**3
    stats = {
        "evaluations": int(evaluations),
        "dense_equivalent": dense,
        "ratio": dense / max(int(evaluations), 1),
        "seconds": time.perf_counter() - t_all,
        "seconds_per_level": [lv["seconds"] for lv in levels],
        "levels": levels,
        "repair": fixed,
        "box": list(out.shape),
    }
    return grid, stats


REPAIR_ROUNDS = 64
"""Most rounds of :func:`_repair_crossings`: the first evaluates the filled ends of every
crossing edge, each later one those that a sign flipped in the round before exposed (a missed
part of a feature is recovered that way, a node's width per round)."""


def _repair_crossings(sub: np.ndarray, lo: np.ndarray, exact: np.ndarray, p: int, sdf_fn: SDFFn,
                      axis: Tensor, chunk: int) -> dict:
    """Evaluate, in place, every filled end of a grid edge across which ``sub`` changes sign.

    sub (X, Y, Z): the grid on a box of voxels holding every inside voxel (so every crossing
    edge); lo (3,): the fine index of its first voxel; exact (X, Y, Z) bool: True where the value
    was evaluated (updated here).
    Marching cubes places a vertex on each crossing edge by its two end values, so once both are
    exact the vertex is the dense grid's. A filled end arises where the field is steeper than the
    refinement rule assumes: a cell left unsplit next to the surface holds the trilinear fill
    of its corners (e.g. −0.028 where the field is −0.0035 on the shipped student). An
    evaluated end whose sign differs from its fill moves the surface, and the edges around it
    are checked in the next round.
    Returns {"rounds", "evaluations"}.
    """
    shape = np.array(sub.shape)
    neg = sub < 0
    ends = []
    for d in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[d], b[d] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        bad = (neg[a] != neg[b]) & ~(exact[a] & exact[b])
        if bad.any():  # rarely: argwhere costs more than the test
            bad = np.argwhere(bad)
            ends += [bad, bad + np.eye(3, dtype=np.int64)[d]]
    done = {"rounds": 0, "evaluations": 0}
    todo = np.unique(np.concatenate(ends), axis=0) if ends else np.zeros((0, 3), np.int64)
    while done["rounds"] < REPAIR_ROUNDS:
        todo = todo[~exact[todo[:, 0], todo[:, 1], todo[:, 2]]]
        if not len(todo):
            break
        i, j, k = todo.T
        g = todo + lo
        values = _eval_keys(sdf_fn, (g[:, 0] * p + g[:, 1]) * p + g[:, 2], p, axis, chunk)
        sub[i, j, k] = values
        exact[i, j, k] = True
        was = neg[i, j, k]
        neg[i, j, k] = values < 0
        done["rounds"] += 1
        done["evaluations"] += len(todo)
        # Only edges at a node whose sign flipped can have started crossing; their other ends
        # are the next round's work where they are still fills.
        flipped = todo[was != (values < 0)]
        nb = (flipped[:, None, :] + _OFF6[None]).reshape(-1, 3)
        home = np.repeat(flipped, len(_OFF6), axis=0)
        ok = ((nb >= 0) & (nb < shape)).all(-1)
        nb, home = nb[ok], home[ok]
        cross = neg[nb[:, 0], nb[:, 1], nb[:, 2]] != neg[home[:, 0], home[:, 1], home[:, 2]]
        todo = np.unique(nb[cross], axis=0) if cross.any() else nb[:0]
    return done


# ------------------------------------------------------------------------------------------------
# Comparing the surfaces of two grids
# ------------------------------------------------------------------------------------------------


def mesh_topology(faces: np.ndarray, n_vertices: int | None = None) -> tuple[int, int]:
    """(Euler characteristic V − E + F, connected components) of a triangle mesh.

    faces: (F, 3) int; only vertices used by faces count. Components are connected through
    shared vertices.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(faces) == 0:
        return 0, 0
    faces = np.asarray(faces, np.int64)
    used, f = unique_integers(faces, return_inverse=True)
    f = f.reshape(-1, 3)
    v = len(used)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    e = len(unique_integers(edges[:, 0] * v + edges[:, 1]))
    adj = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(v, v))
    comps, _ = connected_components(adj, directed=False)
    return int(v - e + len(f)), int(comps)


def surface_agreement(grid_a: np.ndarray, grid_b: np.ndarray, bound: float, level: float = 0.0) -> dict:
    """Marching-cubes surfaces of two (R, R, R) grids compared.

    Returns max_vertex_distance (voxels; the larger of the two one-sided nearest-vertex maxima),
    euler_a, euler_b, components_a, components_b, vertices_a, vertices_b and same_topology
    (equal Euler characteristic and component count).
    """
    from scipy.spatial import cKDTree

    r = grid_a.shape[0]
    voxel = 2.0 * bound / (r - 1)
    va, fa = marching_cubes(grid_a, bound, level)
    vb, fb = marching_cubes(grid_b, bound, level)
    if len(va) and len(vb):
        d_ab = cKDTree(vb).query(va)[0].max()
        d_ba = cKDTree(va).query(vb)[0].max()
        dist = float(max(d_ab, d_ba)) / voxel
    else:
        dist = 0.0 if len(va) == len(vb) else math.inf
    ea, ca = mesh_topology(fa)
    eb, cb = mesh_topology(fb)
    return {"max_vertex_distance": dist, "euler_a": ea, "euler_b": eb, "components_a": ca, "components_b": cb,
                "vertices_a": len(va), "vertices_b": len(vb), "same_topology": (ea == eb and ca == cb)}
