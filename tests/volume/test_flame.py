"""FLAME loader: small fake model files in the real layout (chumpy objects, a SciPy CSC regressor,
Python-2 pickles) load exactly, without chumpy; bad files give one-line InputErrors."""

from __future__ import annotations

import os
import pickle
import struct
import sys
import types
from contextlib import contextmanager
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import scipy.sparse

from panohair.errors import InputError
from panohair.io.safe_pickle import NUMPY_GLOBALS, safe_load
from panohair.volume.flame import FlameModel, load_flame, load_flame_masks

V, F, S, J = 40, 60, 10, 5


# --------------------------------------------------------------------------------------------
# Fake chumpy: classes that pickle under chumpy's names, registered only while dumping
# --------------------------------------------------------------------------------------------

class Ch:
    """Pickles as ``chumpy.ch.Ch``: NEWOBJ + a state dict holding the array under ``x``."""


class Transpose:
    """Pickles as ``chumpy.reordering.transpose`` (any chumpy.* class must be accepted)."""


class OldCSC:
    """Pickles as SciPy < 1.8's ``scipy.sparse.csc.csc_matrix`` with the ``shape`` key."""


class _Reduces:
    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def _name(cls: type, module: str, name: str) -> None:
    cls.__module__, cls.__name__, cls.__qualname__ = module, name, name


_name(Ch, "chumpy.ch", "Ch")
_name(Transpose, "chumpy.reordering", "transpose")
_name(OldCSC, "scipy.sparse.csc", "csc_matrix")


def ch(x: np.ndarray, cls: type = Ch):
    """A chumpy-like object: its __dict__ (the pickled state) has ``x`` plus bookkeeping."""
    obj = cls.__new__(cls)
    obj.__dict__.update({"x": x, "_depends_on_deps": {}, "_dirty_vars": set(), "_itr": None,
                         "label": None, "_status": "undefined"})
    return obj


def old_csc(m: scipy.sparse.csc_matrix) -> OldCSC:
    obj = OldCSC.__new__(OldCSC)
    obj.__dict__.update({"data": m.data, "indices": m.indices, "indptr": m.indptr,
                         "shape": m.shape, "maxprint": 50})
    return obj


@contextmanager
def _fake_modules():
    """chumpy, chumpy.ch, chumpy.reordering and scipy.sparse.csc under our fake classes, in
    sys.modules only for the duration of a dump (the pickler checks a class is importable)."""
    saved = {k: sys.modules.get(k) for k in
             ("chumpy", "chumpy.ch", "chumpy.reordering", "scipy.sparse.csc")}
    chumpy_pkg = types.ModuleType("chumpy")
    ch_mod, reo_mod = types.ModuleType("chumpy.ch"), types.ModuleType("chumpy.reordering")
    old_mod = types.ModuleType("scipy.sparse.csc")
    ch_mod.Ch, reo_mod.transpose, old_mod.csc_matrix = Ch, Transpose, OldCSC
    sys.modules.update({"chumpy": chumpy_pkg, "chumpy.ch": ch_mod, "chumpy.reordering": reo_mod,
                        "scipy.sparse.csc": old_mod})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


class Py2Pickler(pickle._Pickler):
    """Writes what Python 2's pickler wrote: every str/bytes as a Python-2 ``str`` (BINSTRING,
    raw bytes: array data included) and globals under their Python-2 / NumPy 1.x names."""

    dispatch = pickle._Pickler.dispatch.copy()
    _RENAME: ClassVar[dict[str, str]] = {"numpy._core.multiarray": "numpy.core.multiarray",
               "numpy._core.numeric": "numpy.core.numeric",
               "builtins": "__builtin__", "copyreg": "copy_reg"}

    def save_py2_str(self, obj):
        data = obj.encode("latin1") if isinstance(obj, str) else bytes(obj)
        if len(data) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(data)]) + data)
        else:
            self.write(pickle.BINSTRING + struct.pack("<i", len(data)) + data)
        self.memoize(obj)

    def save_global(self, obj, name=None):
        module = self._RENAME.get(obj.__module__, obj.__module__)
        self.write(pickle.GLOBAL + f"{module}\n{name or obj.__qualname__}\n".encode())
        self.memoize(obj)

    dispatch[str] = save_py2_str
    dispatch[bytes] = save_py2_str
    dispatch[types.FunctionType] = save_global


def dump(obj, path: Path, protocol: int = 2, py2: bool = False) -> Path:
    with _fake_modules(), open(path, "wb") as f:
        (Py2Pickler(f, protocol=2) if py2 else pickle.Pickler(f, protocol=protocol)).dump(obj)
    return path


# --------------------------------------------------------------------------------------------
# A small FLAME-like model
# --------------------------------------------------------------------------------------------

def flame_arrays(seed: int = 0) -> dict:
    """Plain arrays of a small model in FLAME's dtypes (float64 data, uint32 faces)."""
    rng = np.random.default_rng(seed)
    regressor = scipy.sparse.random(J, V, density=0.2, format="csc", random_state=seed)
    return {
        "v_template": rng.normal(scale=0.1, size=(V, 3)),
        "f": rng.integers(0, V, size=(F, 3)).astype(np.uint32),
        "shapedirs": rng.normal(scale=1e-3, size=(V, 3, S)),
        "posedirs": rng.normal(scale=1e-3, size=(V, 3, 36)),
        "J_regressor": regressor,
        "weights": rng.dirichlet(np.ones(J), size=V),
        "kintree_table": np.array([[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]], dtype=np.int64),
        "J": rng.normal(size=(J, 3)),
    }


def flame_file(arrays: dict) -> dict:
    """The pickled dict as FLAME stores it: chumpy objects for most arrays, strings as well."""
    out = dict(arrays)
    for key in ("v_template", "shapedirs", "posedirs", "J"):
        if isinstance(out.get(key), np.ndarray):
            out[key] = ch(out[key])
    if isinstance(out.get("weights"), np.ndarray):
        out["weights"] = ch(out["weights"], Transpose)
    out.update({"bs_style": "lbs", "bs_type": "lrotmin"})
    return out


def _message(err: pytest.ExceptionInfo) -> str:
    msg = str(err.value)
    assert "\n" not in msg
    return msg


def _check_model(model: FlameModel, arrays: dict, path: Path) -> None:
    assert model.source == str(path)
    assert model.vertices.dtype == np.float32 and model.vertices.shape == (V, 3)
    np.testing.assert_array_equal(model.vertices, arrays["v_template"].astype(np.float32))
    assert model.faces.dtype == np.int64
    np.testing.assert_array_equal(model.faces, arrays["f"].astype(np.int64))
    assert model.shapedirs.dtype == np.float32
    np.testing.assert_array_equal(model.shapedirs, arrays["shapedirs"].astype(np.float32))
    assert model.j_regressor.dtype == np.float32 and model.j_regressor.shape == (J, V)
    np.testing.assert_array_equal(model.j_regressor,
                                  arrays["J_regressor"].toarray().astype(np.float32))


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("protocol", [0, 1, 2, 4])
def test_fake_flame_loads_exactly_without_chumpy(tmp_path, protocol):
    arrays = flame_arrays()
    path = dump(flame_file(arrays), tmp_path / "generic_model.pkl", protocol)
    assert "chumpy" not in sys.modules  # nothing of chumpy is importable while loading
    _check_model(load_flame(path), arrays, path)


def test_python2_pickle_loads_with_latin1(tmp_path):
    arrays = flame_arrays(1)
    path = dump(flame_file(arrays), tmp_path / "generic_model.pkl", py2=True)
    raw = path.read_bytes()
    assert b"numpy.core.multiarray" in raw and b"_codecs" not in raw  # Python-2 style data
    _check_model(load_flame(path), arrays, path)
    # The array data are Python-2 str: not ASCII, so latin-1 decoding is what makes it load.
    plain = dump({"v_template": arrays["v_template"]}, tmp_path / "plain.pkl", py2=True)
    with pytest.raises(InputError, match="cannot be decoded as ASCII.*encoding='latin1'"):
        safe_load(plain, NUMPY_GLOBALS, encoding="ASCII")
    np.testing.assert_array_equal(
        safe_load(plain, NUMPY_GLOBALS, encoding="latin1")["v_template"], arrays["v_template"])


@pytest.mark.parametrize("kind", ["csc_matrix", "csc_array", "old_scipy", "dense", "chumpy"])
def test_regressor_forms(tmp_path, kind):
    arrays = flame_arrays(2)
    m = arrays["J_regressor"]
    stored = {"csc_matrix": m, "csc_array": scipy.sparse.csc_array(m), "old_scipy": old_csc(m),
              "dense": m.toarray(), "chumpy": ch(m)}[kind]
    path = dump({**flame_file(arrays), "J_regressor": stored}, tmp_path / "m.pkl")
    np.testing.assert_array_equal(load_flame(path).j_regressor, m.toarray().astype(np.float32))


def test_optional_arrays_may_be_absent_and_unknown_keys_are_ignored(tmp_path):
    arrays = flame_arrays(3)
    data = {"v_template": arrays["v_template"], "f": arrays["f"],
            "something_new": {"nested": [1, 2]}, 7: "non-string key"}
    model = load_flame(dump(data, tmp_path / "m.pkl"))
    assert model.shapedirs is None and model.j_regressor is None
    np.testing.assert_array_equal(model.faces, arrays["f"])


def test_shaped_applies_blendshapes(tmp_path):
    arrays = flame_arrays(4)
    model = load_flame(dump(flame_file(arrays), tmp_path / "m.pkl"))
    betas = np.array([1.5, -2.0, 0.25, 3.0])
    expected = arrays["v_template"].copy()
    for k, b in enumerate(betas):
        expected += arrays["shapedirs"][:, :, k] * b
    got = model.shaped(betas)
    assert got.shape == (V, 3) and got.dtype == np.float32
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(model.shaped(), model.vertices)
    np.testing.assert_array_equal(model.shaped(np.zeros(0)), model.vertices)
    assert model.shaped() is not model.vertices
    with pytest.raises(InputError, match="only 10 blendshapes"):
        model.shaped(np.ones(S + 1))
    with pytest.raises(InputError, match="1-D"):
        model.shaped(np.ones((2, 2)))


def test_masks_load(tmp_path):
    rng = np.random.default_rng(5)
    regions = {name: np.sort(rng.choice(V, size=8, replace=False)).astype(np.int64)
               for name in ("scalp", "face", "forehead", "eye_region", "left_eyeball",
                            "right_eyeball", "left_ear", "right_ear", "nose", "lips", "neck",
                            "boundary")}
    regions["face"] = regions["face"].astype(np.uint32)
    for py2 in (False, True):
        path = dump(regions, tmp_path / f"FLAME_masks_{py2}.pkl", py2=py2)
        masks = load_flame_masks(path, n_vertices=V)
        assert list(masks) == list(regions)
        for name, idx in regions.items():
            assert masks[name].dtype == np.int64
            np.testing.assert_array_equal(masks[name], idx)


@pytest.mark.parametrize("value, problem", [
    (np.array([0, 1, V]), f"has vertex indices outside [0, {V}) (min 0, max {V})"),
    (np.array([-1, 2]), "outside [0, 40)"),
    (np.array([[0, 1]]), "has shape (1, 2), expected (K,)"),
    (np.array([0.0, 1.0]), "expected integer vertex indices"),
    ("scalp", "not a numeric array"),
])
def test_bad_masks(tmp_path, value, problem):
    path = dump({"face": np.arange(3), "scalp": value}, tmp_path / "masks.pkl")
    with pytest.raises(InputError) as err:
        load_flame_masks(path, n_vertices=V)
    msg = _message(err)
    assert msg.startswith(f"{path}: mask 'scalp' ") and problem in msg


def test_masks_without_a_vertex_count_still_refuse_negative_indices(tmp_path):
    path = dump({"scalp": np.array([3, 10_000])}, tmp_path / "masks.pkl")
    assert load_flame_masks(path)["scalp"].tolist() == [3, 10_000]
    path = dump({"scalp": np.array([-3])}, tmp_path / "neg.pkl")
    with pytest.raises(InputError, match="negative vertex indices"):
        load_flame_masks(path)


# --------------------------------------------------------------------------------------------
# Bad files
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("loader", [load_flame, load_flame_masks])
def test_code_in_the_file_is_refused_and_never_runs(tmp_path, loader):
    marker = tmp_path / "pwned"
    data = flame_file(flame_arrays())
    data["v_template"] = _Reduces(os.system, f"touch {marker}")
    path = dump(data, tmp_path / "model.pkl")
    with pytest.raises(InputError) as err:
        loader(path)
    msg = _message(err)
    assert f"refusing to load {os.system.__module__}.system from {path}" in msg
    assert not marker.exists()


def test_code_inside_a_chumpy_state_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    data = flame_file(flame_arrays())
    data["shapedirs"].__dict__["_cache"] = _Reduces(os.system, f"touch {marker}")
    path = dump(data, tmp_path / "model.pkl")
    with pytest.raises(InputError, match="refusing to load"):
        load_flame(path)
    assert not marker.exists()


def test_non_csc_scipy_classes_are_refused(tmp_path):
    data = {**flame_file(flame_arrays()), "J_regressor": scipy.sparse.coo_matrix(np.eye(J, V))}
    path = dump(data, tmp_path / "model.pkl")
    with pytest.raises(InputError, match=r"refusing to load scipy\.sparse\._coo\.coo_matrix"):
        load_flame(path)


def test_truncated_file(tmp_path):
    path = dump(flame_file(flame_arrays()), tmp_path / "model.pkl")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError) as err:
        load_flame(path)
    assert _message(err).startswith(f"{path} is not a valid pickle (truncated or corrupt: ")


def test_missing_file_and_not_a_pickle(tmp_path):
    with pytest.raises(InputError) as err:
        load_flame(tmp_path / "generic_model.pkl")
    assert _message(err) == f"{tmp_path / 'generic_model.pkl'} does not exist"
    text = tmp_path / "readme.pkl"
    text.write_text("FLAME is available from flame.is.tue.mpg.de\n")
    with pytest.raises(InputError, match="is not a valid pickle"):
        load_flame(text)


def test_top_level_must_be_a_dict(tmp_path):
    path = dump([np.zeros((V, 3))], tmp_path / "model.pkl")
    with pytest.raises(InputError) as err:
        load_flame(path)
    assert _message(err) == (f"{path}: not a FLAME model (the pickle holds a list, "
                             "expected a dict)")


@pytest.mark.parametrize("key", ["v_template", "f"])
def test_missing_keys(tmp_path, key):
    data = flame_file(flame_arrays())
    del data[key]
    path = dump(data, tmp_path / "model.pkl")
    with pytest.raises(InputError) as err:
        load_flame(path)
    msg = _message(err)
    assert msg.startswith(f"{path}: not a FLAME model (missing '{key}'")


@pytest.mark.parametrize("key, value, problem", [
    ("v_template", np.zeros((V, 2)), f"v_template has shape ({V}, 2), expected (V, 3) with V >= 4"),
    ("v_template", np.zeros((3, 3)), "v_template has shape (3, 3), expected (V, 3) with V >= 4"),
    ("v_template", np.full((V, 3), np.nan), "v_template has non-finite values"),
    ("v_template", np.array(["a"] * 3), "v_template is not a numeric array"),
    ("f", np.zeros((F, 4), np.int32), f"f (faces) has shape ({F}, 4), expected (F, 3)"),
    ("f", np.zeros((F, 3), np.float64), "f (faces) has dtype float64, expected integer"),
    ("f", np.full((F, 3), V, np.uint32), f"f (faces) has vertex indices outside [0, {V})"),
    ("f", np.full((F, 3), -1, np.int64), f"f (faces) has vertex indices outside [0, {V})"),
    ("shapedirs", np.zeros((V - 1, 3, S)),
     f"shapedirs has shape ({V - 1}, 3, {S}), expected (V, 3, S) = ({V}, 3, S)"),
    ("shapedirs", np.zeros((V, 3)), "shapedirs has shape"),
    ("J_regressor", scipy.sparse.csc_matrix(np.ones((J, V + 1))),
     f"J_regressor has shape ({J}, {V + 1}), expected (J, V) = (J, {V})"),
])
def test_bad_arrays(tmp_path, key, value, problem):
    data = flame_file(flame_arrays())
    data[key] = ch(value) if key in ("v_template", "shapedirs") else value
    path = dump(data, tmp_path / "model.pkl")
    with pytest.raises(InputError) as err:
        load_flame(path)
    msg = _message(err)
    assert msg.startswith(f"{path}: ") and problem in msg


def test_chumpy_object_without_its_array(tmp_path):
    data = flame_file(flame_arrays())
    del data["shapedirs"].__dict__["x"]
    path = dump(data, tmp_path / "model.pkl")
    with pytest.raises(InputError) as err:
        load_flame(path)
    assert _message(err) == (f"{path}: shapedirs is a chumpy.ch.Ch object without a stored "
                             "array (no 'x' in its state)")


def test_corrupt_sparse_regressor(tmp_path):
    arrays = flame_arrays()
    bad = old_csc(arrays["J_regressor"])
    bad.indices = bad.indices + V  # row indices past the matrix
    path = dump({**flame_file(arrays), "J_regressor": bad}, tmp_path / "model.pkl")
    with pytest.raises(InputError) as err:
        load_flame(path)
    assert _message(err).startswith(f"{path}: J_regressor is not a valid sparse CSC matrix (")
