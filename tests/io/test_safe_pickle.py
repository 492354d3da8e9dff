"""Restricted unpickler: plain data round-trips, code-running globals are refused before anything
runs, Python-2 names are mapped, damaged files give one-line InputErrors."""

from __future__ import annotations

import collections
import os
import pickle
import subprocess
import sys
import types

import numpy as np
import pytest

from panohair.errors import InputError
from panohair.io.safe_pickle import (
    NUMPY_GLOBALS,
    PY_GLOBALS,
    AllowList,
    Holder,
    RefusedGlobal,
    holder_class,
    safe_load,
)

PLAIN = {**NUMPY_GLOBALS, **PY_GLOBALS}


def _one_line(err: pytest.ExceptionInfo) -> str:
    msg = str(err.value)
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------------------------------------
# Plain data
# --------------------------------------------------------------------------------------------

def _sample() -> dict:
    rng = np.random.default_rng(0)
    return {
        "f64": rng.normal(size=(4, 3)),
        "f32_fortran": np.asfortranarray(rng.normal(size=(3, 5)).astype(np.float32)),
        "special": np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324]),
        "i64": np.array([-(2**63), 2**63 - 1, 0], dtype=np.int64),
        "u8": np.arange(256, dtype=np.uint8),
        "big_endian": np.arange(6, dtype=">i4").reshape(2, 3),
        "bool": np.array([True, False]),
        "empty": np.zeros((0, 3), np.float32),
        "zero_d": np.array(7.5),
        "unicode": np.array(["scalp", "face"]),
        "structured": np.array([(1, 2.0)], dtype=[("a", "<i2"), ("b", "<f8")]),
        "scalar_f32": np.float32(1.25),
        "scalar_i64": np.int64(-3),
        "ordered": collections.OrderedDict([("b", 1), ("a", np.arange(3))]),
        "py": [1, 2.5, "text", b"\x00\xff", (1, 2), {3, 4}, frozenset({5}), None, True, 1 + 2j],
    }


def _assert_same(a, b) -> None:
    assert type(a) is type(b), (type(a), type(b))
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.flags.f_contiguous == b.flags.f_contiguous
        assert a.tobytes() == b.tobytes()  # bit-exact, NaN payloads and -0.0 included
    elif isinstance(a, np.generic):
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()
    elif isinstance(a, dict):
        assert list(a) == list(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        assert a == b


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_numpy_and_plain_data_round_trip(protocol):
    # The reference is what the unrestricted unpickler gives (NumPy itself normalises some
    # byte orders on the way), and that must equal the original values.
    data = _sample()
    raw = pickle.dumps(data, protocol=protocol)
    expected = pickle.loads(raw)
    np.testing.assert_array_equal(expected["big_endian"], data["big_endian"])
    _assert_same(safe_load(raw, PLAIN), expected)
    _assert_same({k: v for k, v in expected.items() if k != "big_endian"},
                 {k: v for k, v in data.items() if k != "big_endian"})


def test_loads_from_a_path(tmp_path):
    path = tmp_path / "arrays.pkl"
    data = {"a": np.arange(5.0)}
    path.write_bytes(pickle.dumps(data, protocol=2))
    _assert_same(safe_load(path, NUMPY_GLOBALS), data)
    _assert_same(safe_load(str(path), NUMPY_GLOBALS), data)


def test_both_numpy_core_spellings_are_allowed():
    for core in ("numpy.core", "numpy._core"):
        assert (f"{core}.multiarray", "_reconstruct") in NUMPY_GLOBALS
        assert (f"{core}.multiarray", "scalar") in NUMPY_GLOBALS
    # A NumPy 1.x pickle names numpy.core; rewrite a 2.x one to check it resolves.
    raw = pickle.dumps(np.arange(4.0), protocol=2)
    if b"numpy._core" in raw:
        raw1 = raw.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
        np.testing.assert_array_equal(safe_load(raw1, NUMPY_GLOBALS), np.arange(4.0))


def test_allow_lists_hold_no_code_running_names():
    dangerous_modules = {"os", "posix", "nt", "subprocess", "sys", "importlib", "runpy", "shutil",
                         "socket", "pickle", "marshal", "types", "ctypes", "code", "codeop"}
    dangerous_builtins = {"eval", "exec", "compile", "getattr", "setattr", "delattr",
                          "__import__", "open", "globals", "locals", "vars", "input",
                          "breakpoint", "type", "super", "staticmethod", "classmethod"}
    for module, name in PLAIN:
        assert module.split(".")[0] not in dangerous_modules, (module, name)
        if module == "builtins":
            assert name not in dangerous_builtins, name
    for value in PLAIN.values():
        assert value not in (eval, exec, compile, getattr, setattr, __import__, open, os.system)


# --------------------------------------------------------------------------------------------
# Refused globals: nothing runs
# --------------------------------------------------------------------------------------------

class _Reduces:
    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def test_eval_is_refused():
    raw = pickle.dumps({"x": _Reduces(eval, "1 + 1")}, protocol=2)
    with pytest.raises(RefusedGlobal) as err:
        safe_load(raw, PLAIN, name="model.pkl")
    assert _one_line(err) == ("refusing to load builtins.eval from model.pkl: "
                              "only plain data is allowed")


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_os_system_is_refused_and_does_not_run(tmp_path, protocol):
    marker = tmp_path / "pwned"
    path = tmp_path / "model.pkl"
    path.write_bytes(pickle.dumps([np.zeros(2), _Reduces(os.system, f"touch {marker}")],
                                  protocol=protocol))
    with pytest.raises(InputError) as err:
        safe_load(path, PLAIN)
    msg = _one_line(err)
    assert f"refusing to load {os.system.__module__}.system from {path}" in msg
    assert not marker.exists()


def test_subprocess_popen_is_refused_and_does_not_run(tmp_path):
    marker = tmp_path / "pwned"
    raw = pickle.dumps(_Reduces(subprocess.Popen, ["touch", str(marker)]), protocol=2)
    with pytest.raises(InputError, match=r"subprocess\.Popen"):
        safe_load(raw, PLAIN)
    assert not marker.exists()


def test_python2_names_of_refused_globals_are_refused():
    # Protocol-0 GLOBAL written by Python 2: `__builtin__.eval`; maps to builtins.eval, refused
    # (and named by its Python 3 name).
    raw = b"c__builtin__\neval\n(S'1+1'\ntR."
    with pytest.raises(RefusedGlobal, match=r"refusing to load builtins\.eval from <bytes>"):
        safe_load(raw, PLAIN)


def test_a_name_must_be_listed_exactly():
    raw = pickle.dumps(np.arange(3), protocol=2)
    with pytest.raises(RefusedGlobal, match=r"\.ndarray"):
        safe_load(raw, {k: v for k, v in NUMPY_GLOBALS.items() if k != ("numpy", "ndarray")})


# --------------------------------------------------------------------------------------------
# Python-2 name mapping
# --------------------------------------------------------------------------------------------

def test_builtin_module_is_mapped_for_allowed_names():
    raw = b"c__builtin__\nset\n((lp0\nI1\naI2\natR."  # Python 2: set([1, 2]), protocol 0
    assert safe_load(raw, PLAIN) == {1, 2}


def test_copy_reg_module_is_mapped_for_allowed_names():
    sentinel = object()
    calls = []

    def fake_reconstructor(*args):
        calls.append(args)
        return sentinel

    raw = b"ccopy_reg\n_reconstructor\n(I1\nI2\ntR."
    assert safe_load(raw, {("copyreg", "_reconstructor"): fake_reconstructor}) is sentinel
    assert calls == [(1, 2)]


class _Plain:
    """Pickled as ``copy_reg._reconstructor(cls, object, None)`` + state under protocols 0/1."""


def test_protocol0_instances_become_holders(monkeypatch):
    module = types.ModuleType("fakelib.things")
    _Plain.__module__ = "fakelib.things"
    module._Plain = _Plain
    obj = _Plain()
    obj.x = np.arange(3.0)
    with monkeypatch.context() as m:
        m.setitem(sys.modules, "fakelib", types.ModuleType("fakelib"))
        m.setitem(sys.modules, "fakelib.things", module)
        raw = pickle.dumps(obj, protocol=0)
    assert b"copy_reg\n_reconstructor" in raw and b"__builtin__\nobject" in raw
    held = safe_load(raw, AllowList(PLAIN, holder_modules=("fakelib",)))
    assert isinstance(held, Holder) and held.qualified_name == "fakelib.things._Plain"
    np.testing.assert_array_equal(held.state["x"], np.arange(3.0))


def test_safe_reconstructor_refuses_other_bases():
    # copyreg._reconstructor(collections.OrderedDict, collections.OrderedDict, None) would call
    # a real class's __new__/__init__; only holders on `object` are accepted.
    raw = (b"ccopy_reg\n_reconstructor\n(ccollections\nOrderedDict\n"
           b"ccollections\nOrderedDict\nNtR.")
    with pytest.raises(InputError, match="copyreg._reconstructor"):
        safe_load(raw, PLAIN)


# --------------------------------------------------------------------------------------------
# Holders
# --------------------------------------------------------------------------------------------

def test_holder_records_new_args_call_args_and_state():
    cls = holder_class("lib.mod.Thing")
    assert issubclass(cls, Holder) and cls is not holder_class("lib.mod.Thing")
    assert cls.qualified_name == "lib.mod.Thing" and cls.__name__ == "Thing"
    allowed = {("lib.mod", "Thing"): cls}
    # NEWOBJ (protocol 2): cls.__new__(cls, 1, 2); BUILD: __setstate__({...}).
    newobj = b"\x80\x02clib.mod\nThing\nK\x01K\x02\x86\x81}X\x01\x00\x00\x00aK\x03sb."
    held = safe_load(newobj, allowed)
    assert type(held) is cls and held.args == (1, 2) and held.state == {"a": 3}
    # REDUCE: cls("v") — a class called like a function.
    called = safe_load(b"clib.mod\nThing\n(S'v'\ntR.", allowed)
    assert called.args == ("v",) and called.state is None
    # List/dict subclasses: APPENDS and SETITEMS are recorded.
    items = safe_load(b"\x80\x02clib.mod\nThing\n)\x81(K\x01K\x02e.", allowed)
    assert items.list_items == [1, 2]
    mapping = safe_load(b"\x80\x02clib.mod\nThing\n)\x81X\x01\x00\x00\x00kK\x05s.", allowed)
    assert mapping.dict_items == {"k": 5}


def test_holder_classes_cannot_be_altered_by_a_file():
    cls = holder_class("lib.Thing")
    # GLOBAL lib.Thing; BUILD (None, {"__setstate__": 1}) → setattr on the class: refused.
    raw = b"clib\nThing\n(N(dV__setstate__\nI1\nstb."
    with pytest.raises(InputError, match="not a valid pickle"):
        safe_load(raw, {("lib", "Thing"): cls})
    assert cls.__setstate__ is Holder.__setstate__


def test_allowed_python_functions_cannot_be_altered_by_a_file():
    core = "numpy._core"
    func = NUMPY_GLOBALS[(f"{core}.numeric", "_frombuffer")]
    before = func.__defaults__
    raw = f"c{core}.numeric\n_frombuffer\n(N(dV__defaults__\n(I1\ntstb.".encode()
    with pytest.raises(InputError, match="not a valid pickle"):
        safe_load(raw, NUMPY_GLOBALS)
    assert func.__defaults__ == before


def test_allow_list_maps_module_prefixes_to_holders():
    allowed = AllowList({("numpy", "ndarray"): np.ndarray}, holder_modules=("chumpy",))
    assert allowed[("numpy", "ndarray")] is np.ndarray
    ch = allowed[("chumpy.ch", "Ch")]
    assert issubclass(ch, Holder) and allowed[("chumpy.ch", "Ch")] is ch
    assert ("chumpy.reordering", "transpose") in allowed
    assert ("chumpyx", "Ch") not in allowed and ("os", "system") not in allowed
    assert ("numpy", "ndarray") in set(allowed)


# --------------------------------------------------------------------------------------------
# Damaged and missing files
# --------------------------------------------------------------------------------------------

def test_missing_file(tmp_path):
    with pytest.raises(InputError) as err:
        safe_load(tmp_path / "nope.pkl", PLAIN)
    assert _one_line(err) == f"{tmp_path / 'nope.pkl'} does not exist"


def test_a_directory_is_not_a_file(tmp_path):
    with pytest.raises(InputError, match="is not a file"):
        safe_load(tmp_path, PLAIN)


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_truncated_file(tmp_path, protocol):
    raw = pickle.dumps(_sample(), protocol=protocol)
    path = tmp_path / "half.pkl"
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError) as err:
        safe_load(path, PLAIN)
    assert _one_line(err).startswith(f"{path} is not a valid pickle (truncated or corrupt: ")


@pytest.mark.parametrize("raw", [b"", b"hello world", b"\x80\x02}q\x00(", b"\x80\x02h\x05."])
def test_garbage_is_not_a_valid_pickle(raw):
    with pytest.raises(InputError) as err:
        safe_load(raw, PLAIN, name="junk.pkl")
    assert _one_line(err).startswith("junk.pkl is not a valid pickle (truncated or corrupt: ")


def test_persistent_ids_need_a_handler():
    class P(pickle.Pickler):
        def persistent_id(self, obj):
            return "tensor0" if isinstance(obj, np.ndarray) else None

    import io

    buf = io.BytesIO()
    P(buf, protocol=2).dump({"w": np.zeros(2)})
    with pytest.raises(InputError, match="not a valid pickle"):
        safe_load(buf.getvalue(), PLAIN)
    assert safe_load(buf.getvalue(), PLAIN, persistent_load=lambda pid: pid.upper()) == {
        "w": "TENSOR0"}
