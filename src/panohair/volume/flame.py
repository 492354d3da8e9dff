"""FLAME model files, read without chumpy and without running code from the file.

FLAME (``generic_model.pkl`` of FLAME 2020; ``flame2023.pkl`` has the same layout) is a Python-2
pickle of a dict, read here with latin-1 decoding. The keys used:

- ``v_template`` (V, 3): the neutral head, in metres; real FLAME has V = 5023.
- ``f`` (F, 3): triangles, vertex indices; real FLAME has F = 9976.
- ``shapedirs`` (V, 3, S): linear blendshapes; in FLAME S = 400, columns 0–299 identity (shape),
  300–399 expression.
- ``J_regressor`` (J, V): joint regressor, a SciPy sparse CSC matrix (J = 5); returned dense.

Also present and not read: ``posedirs`` (V, 3, 36), ``weights`` (V, 5), ``kintree_table`` (2, 5),
``J`` (5, 3), ``bs_style``/``bs_type`` and others; unknown keys are ignored.

Several arrays (``shapedirs`` always, often ``v_template`` and others) are chumpy objects
(``chumpy.ch.Ch`` and friends) whose pickled state holds the array under ``x``. Chumpy is not
needed: every ``chumpy.*`` global becomes a :class:`~panohair.io.safe_pickle.Holder` and each
holder is replaced by ``np.asarray(state["x"])``. The sparse regressor's class is allowed only
under its exact SciPy names, also as a holder, and rebuilt from its ``data``/``indices``/``indptr``.
Nothing else outside plain NumPy data is accepted (see :mod:`panohair.io.safe_pickle`).

The masks file (``FLAME_masks.pkl``, a separate download) is a pickle of a dict: region name
(``scalp``, ``face``, ``forehead``, ``eye_region``, ``left_eyeball``, ``right_eyeball``,
``left_ear``, ``right_ear``, ``nose``, ``lips``, ``neck``, ``boundary``, ...) → vertex indices.

Every problem with a file is a one-line :class:`~panohair.errors.InputError` naming the file.
Sizes are not fixed to FLAME's, so small synthetic files in the same layout load too.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse

from panohair.errors import InputError
from panohair.io.safe_pickle import (
    NUMPY_GLOBALS,
    PY_GLOBALS,
    AllowList,
    Holder,
    holder_class,
    safe_load,
)

__all__ = ["FlameModel", "load_flame", "load_flame_masks"]

#: The SciPy class names a pickled CSC matrix can carry (old module, new module, array API).
_CSC_CLASSES = (
    ("scipy.sparse.csc", "csc_matrix"),
    ("scipy.sparse._csc", "csc_matrix"),
    ("scipy.sparse._csc", "csc_array"),
)
_CSC_NAMES = frozenset(f"{m}.{n}" for m, n in _CSC_CLASSES)
#: Most joints accepted in a regressor (FLAME has 5); bounds the dense copy of a hostile file.
_MAX_JOINTS = 1024
#: How deep a chumpy object may wrap another before the file is called corrupt.
_MAX_NESTING = 8


@dataclass
class FlameModel:
    """A FLAME head model (or any file in its layout).

    vertices: (V, 3) float32, ``v_template``, in FLAME's own units (metres).
    faces: (F, 3) int64 triangles, indices into ``vertices``.
    shapedirs: (V, 3, S) float32 blendshapes, or None when the file has none.
    j_regressor: (J, V) float32 joint regressor (dense), or None when the file has none.
    source: the file it was read from.
    """

    vertices: np.ndarray
    faces: np.ndarray
    shapedirs: np.ndarray | None
    j_regressor: np.ndarray | None
    source: str

    def shaped(self, betas: np.ndarray | None = None) -> np.ndarray:
        """Vertices with blendshapes applied: ``v_template + shapedirs[..., :n] @ betas``.

        betas: (n,) coefficients for the first n blendshape columns (FLAME: 0–299 identity, then
        expression), or None / empty for the template itself. Returns a new (V, 3) float32 array.
        """
        if betas is None:
            return self.vertices.copy()
        b = np.asarray(betas, dtype=np.float32)
        if b.ndim != 1:
            raise InputError(f"betas must be a 1-D array of shape coefficients, got shape {b.shape}")
        if not np.all(np.isfinite(b)):
            raise InputError("betas contain non-finite values")
        n = b.shape[0]
        if n == 0:
            return self.vertices.copy()
        if self.shapedirs is None:
            raise InputError(f"{self.source} has no shapedirs; cannot apply {n} shape coefficients")
        if n > self.shapedirs.shape[2]:
            raise InputError(f"{n} shape coefficients given but {self.source} has only "
                             f"{self.shapedirs.shape[2]} blendshapes")
        offsets = self.shapedirs[..., :n] @ b  # (V, 3, n) @ (n,) → (V, 3)
        return (self.vertices + offsets).astype(np.float32, copy=False)


# --------------------------------------------------------------------------------------------
# Turning holders back into arrays
# --------------------------------------------------------------------------------------------

def _flame_globals() -> AllowList:
    """A fresh allow-list per file: NumPy data, plain builtins, SciPy CSC and any chumpy class
    as holders (fresh holder classes, so nothing one file does carries over to the next)."""
    fixed: dict[tuple[str, str], object] = {**NUMPY_GLOBALS, **PY_GLOBALS}
    for module, name in _CSC_CLASSES:
        fixed[(module, name)] = holder_class(f"{module}.{name}")
    return AllowList(fixed, holder_modules=("chumpy",))


def _unwrap(value: Any, key: str, source: str, depth: int = 0) -> Any:
    """A chumpy holder → the NumPy array in its state's ``x``; a CSC holder → a SciPy matrix;
    anything else unchanged."""
    if not isinstance(value, Holder):
        return value
    if value.qualified_name in _CSC_NAMES:
        return _csc_from_holder(value, key, source)
    state = value.state
    if not isinstance(state, dict) or "x" not in state:
        raise InputError(f"{source}: {key} is a {value.qualified_name} object without a stored "
                         "array (no 'x' in its state)")
    if depth >= _MAX_NESTING:
        raise InputError(f"{source}: {key} nests chumpy objects more than {_MAX_NESTING} deep")
    return _unwrap(state["x"], key, source, depth + 1)


def _csc_from_holder(holder: Holder, key: str, source: str) -> scipy.sparse.csc_matrix:
    """Rebuild a pickled SciPy CSC matrix from its state dict (``data``, ``indices``,
    ``indptr``, and ``_shape`` in newer SciPy or ``shape`` in older)."""
    state = holder.state
    if not isinstance(state, dict):
        raise InputError(f"{source}: {key} is a sparse matrix without its data")
    missing = [k for k in ("data", "indices", "indptr") if k not in state]
    shape = state.get("_shape", state.get("shape"))
    if shape is None:
        missing.append("_shape")
    if missing:
        raise InputError(f"{source}: {key} is a sparse matrix missing {', '.join(missing)}")
    try:
        shape = tuple(int(s) for s in shape)
        if len(shape) != 2 or min(shape) < 0:
            raise ValueError(f"shape {shape}")
        matrix = scipy.sparse.csc_matrix(
            (np.asarray(state["data"]), np.asarray(state["indices"]), np.asarray(state["indptr"])),
            shape=shape)
        matrix.check_format(full_check=True)  # indices in range, indptr monotone
    except (TypeError, ValueError, IndexError, OverflowError) as e:
        reason = " ".join(str(e).split())[:160]
        raise InputError(f"{source}: {key} is not a valid sparse CSC matrix ({reason})") from None
    return matrix


def _numeric(value: Any, key: str, source: str) -> np.ndarray:
    """``value`` as a NumPy array of real numbers (int, uint or float), else InputError."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as e:
        raise InputError(f"{source}: {key} is not an array ({e})") from None
    if arr.dtype.kind not in "iuf":
        raise InputError(f"{source}: {key} is not a numeric array (dtype {arr.dtype})")
    return arr


def _indices(arr: np.ndarray, key: str, source: str, n: int | None) -> np.ndarray:
    """Integer array → int64, checked to lie in [0, n) (or ≥ 0 when n is None)."""
    if arr.dtype.kind not in "iu":
        raise InputError(f"{source}: {key} has dtype {arr.dtype}, expected integer vertex indices")
    if arr.size:
        lo, hi = int(arr.min()), int(arr.max())  # before the cast: uint64 may exceed int64
        if n is not None and (lo < 0 or hi >= n):
            raise InputError(f"{source}: {key} has vertex indices outside [0, {n}) "
                             f"(min {lo}, max {hi})")
        if lo < 0:
            raise InputError(f"{source}: {key} has negative vertex indices (min {lo})")
    return arr.astype(np.int64)


def _as_str_keys(data: dict, source: str) -> dict[str, Any]:
    # Python-2 ``str`` keys decode to str with encoding="latin1"; bytes keys (files written by
    # Python 3 from bytes) are decoded the same way.
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(k, bytes):
            k = k.decode("latin1")
        if isinstance(k, str):
            out[k] = v
    return out


def _load_dict(path: str | os.PathLike, allowed: Any, what: str) -> tuple[str, dict[str, Any]]:
    source = str(path)
    data = safe_load(path, allowed, encoding="latin1")
    if not isinstance(data, dict):
        raise InputError(f"{source}: not a {what} (the pickle holds a {type(data).__name__}, "
                         "expected a dict)")
    return source, _as_str_keys(data, source)


# --------------------------------------------------------------------------------------------
# Public loaders
# --------------------------------------------------------------------------------------------

def load_flame(path: str | os.PathLike) -> FlameModel:
    """Read a FLAME model pickle (see the module docstring for the layout) into a FlameModel.

    Requires ``v_template`` (V, 3) with V ≥ 4 finite values and ``f`` (F, 3) integer indices in
    [0, V); ``shapedirs`` (V, 3, S) and ``J_regressor`` (J, V) are optional and checked when
    present. Raises InputError (one line, naming the file) for: a missing file; not a pickle,
    truncated or corrupt; a refused global (nothing from the file is run); a top level that is not
    a dict; missing keys; wrong shapes, dtypes or out-of-range faces.
    """
    source, data = _load_dict(path, _flame_globals(), "FLAME model")
    missing = [k for k in ("v_template", "f") if k not in data]
    if missing:
        raise InputError(f"{source}: not a FLAME model (missing {', '.join(map(repr, missing))}; "
                         f"keys found: {', '.join(sorted(data)[:8]) or 'none'})")

    v = _numeric(_unwrap(data["v_template"], "v_template", source), "v_template", source)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise InputError(f"{source}: v_template has shape {v.shape}, expected (V, 3) with V >= 4")
    vertices = v.astype(np.float32)
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{source}: v_template has non-finite values")
    n_vertices = vertices.shape[0]

    f = _numeric(_unwrap(data["f"], "f", source), "f (faces)", source)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
        raise InputError(f"{source}: f (faces) has shape {f.shape}, expected (F, 3) with F >= 1")
    faces = _indices(f, "f (faces)", source, n_vertices)

    shapedirs = None
    if data.get("shapedirs") is not None:
        s = _numeric(_unwrap(data["shapedirs"], "shapedirs", source), "shapedirs", source)
        if s.ndim != 3 or s.shape[:2] != (n_vertices, 3):
            raise InputError(f"{source}: shapedirs has shape {s.shape}, expected "
                             f"(V, 3, S) = ({n_vertices}, 3, S)")
        shapedirs = s.astype(np.float32)
        if not np.all(np.isfinite(shapedirs)):
            raise InputError(f"{source}: shapedirs has non-finite values")

    j_regressor = None
    if data.get("J_regressor") is not None:
        j = _unwrap(data["J_regressor"], "J_regressor", source)
        shape = j.shape if scipy.sparse.issparse(j) else _numeric(j, "J_regressor", source).shape
        if len(shape) != 2 or shape[1] != n_vertices or not 1 <= shape[0] <= _MAX_JOINTS:
            raise InputError(f"{source}: J_regressor has shape {tuple(shape)}, expected "
                             f"(J, V) = (J, {n_vertices}) with 1 <= J <= {_MAX_JOINTS}")
        dense = j.toarray() if scipy.sparse.issparse(j) else np.asarray(j)
        j_regressor = _numeric(dense, "J_regressor", source).astype(np.float32)

    return FlameModel(vertices=vertices, faces=faces, shapedirs=shapedirs,
                      j_regressor=j_regressor, source=source)


def load_flame_masks(path: str | os.PathLike, n_vertices: int | None = None) -> dict[str, np.ndarray]:
    """Read ``FLAME_masks.pkl``: region name → (K,) int64 vertex indices (file order kept).

    n_vertices: when given (e.g. ``len(model.vertices)``), every index must lie in
    [0, n_vertices); indices are always checked to be ≥ 0. Raises InputError (one line, naming
    the file and region) for the file problems of :func:`load_flame` and for a region that is not
    a 1-D integer array or has out-of-range indices.
    """
    allowed = AllowList({**NUMPY_GLOBALS, **PY_GLOBALS})
    source, data = _load_dict(path, allowed, "FLAME masks file")
    masks: dict[str, np.ndarray] = {}
    for name, value in data.items():
        arr = _numeric(value, f"mask {name!r}", source)
        if arr.ndim != 1:
            raise InputError(f"{source}: mask {name!r} has shape {arr.shape}, expected (K,) "
                             "vertex indices")
        masks[name] = _indices(arr, f"mask {name!r}", source, n_vertices)
    return masks
