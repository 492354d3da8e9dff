"""A restricted unpickler: reconstruct plain data from a pickle, never run code from it.

Why: a pickle is a small program. Its ``GLOBAL``/``STACK_GLOBAL`` opcodes import any name and its
``REDUCE`` opcode calls it, so ``pickle.load`` on a downloaded file (a FLAME model, a PanoHead
checkpoint) can run ``os.system(...)`` before a single byte of data is returned. We only ever want
the data in such files — arrays, dicts, strings, numbers — so :func:`safe_load` resolves globals
through an explicit allow-list and refuses every other name with a one-line
:class:`~panohair.errors.InputError`; nothing from a refused file is called.

Policy:

- Only ``allowed[(module, name)]`` is ever returned for a global. Python-2 names are first mapped
  the way the standard library maps them (``copy_reg`` → ``copyreg``, ``__builtin__`` →
  ``builtins``, ...), so one allow-list serves Python-2 and Python-3 pickles.
- The allow-lists here (:data:`NUMPY_GLOBALS`, :data:`PY_GLOBALS`) hold only constructors of plain
  data. Nothing that imports, evaluates, looks up attributes or touches the OS is ever allowed
  (no ``builtins.eval/exec/getattr/__import__``, no ``os``, ``posix``, ``subprocess``, ...).
- Classes of other libraries whose *data* we want (chumpy arrays, SciPy sparse matrices) are not
  imported at all: they are mapped to :class:`Holder` subclasses (see :func:`holder_class`,
  :class:`AllowList`) that merely record the arguments and state the pickle gives them; the caller
  then rebuilds plain arrays from that record.
- Python functions on the allow-list are handed out wrapped, so a file's ``BUILD`` opcode cannot
  set attributes (``__defaults__``, ...) on the real function for the rest of the process; holder
  classes are read-only for the same reason.

Bad files give one-line InputErrors: missing (``... does not exist``), truncated or corrupt
(``... is not a valid pickle (truncated or corrupt: <reason>)``), a refused global
(``refusing to load posix.system from model.pkl: only plain data is allowed``).
"""

from __future__ import annotations

import _codecs
import _compat_pickle
import collections
import io
import os
import pickle
import struct
import types
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from panohair.errors import InputError

if TYPE_CHECKING:  # typing.Self is Python >= 3.11
    from typing_extensions import Self

__all__ = [
    "NUMPY_GLOBALS",
    "PY_GLOBALS",
    "AllowList",
    "Holder",
    "RefusedGlobal",
    "holder_class",
    "safe_load",
]

#: Longest exception text quoted in a "not a valid pickle" message.
_MAX_REASON = 200


class RefusedGlobal(InputError):
    """A pickle asked for a global that is not on the allow-list (nothing was called)."""


# --------------------------------------------------------------------------------------------
# Holders: stand-ins for classes we want the data of but will not import
# --------------------------------------------------------------------------------------------

class _ReadOnlyClass(type):
    """Metaclass of holders: a pickle's ``BUILD`` opcode may ``setattr`` on any object on the
    stack, classes included; refusing it keeps one file from altering a holder class."""

    def __setattr__(cls, key: str, value: Any) -> None:
        raise AttributeError(f"holder class {cls.__qualname__} is read-only")

    def __delattr__(cls, key: str) -> None:
        raise AttributeError(f"holder class {cls.__qualname__} is read-only")


class Holder(metaclass=_ReadOnlyClass):
    """Records what a pickle does to an object of a class we do not import.

    Attributes (per instance): ``args``/``kwargs`` — the arguments of ``cls.__new__`` (pickle
    protocol 2+ ``NEWOBJ``) or of calling the class (``REDUCE``); ``state`` — what was passed to
    ``__setstate__`` (``BUILD``), usually the original object's ``__dict__``; ``list_items`` and
    ``dict_items`` — what ``append``/``extend``/``__setitem__`` received (list/dict subclasses).
    The class attribute ``qualified_name`` is the global it stands for, e.g. ``"chumpy.ch.Ch"``.
    Defaults live on the class so an instance made by ``object.__new__`` is still complete.
    """

    qualified_name: ClassVar[str] = "?"
    args: tuple = ()
    kwargs: dict | None = None
    state: Any = None
    list_items: list | None = None
    dict_items: dict | None = None

    def __new__(cls, *args: Any, **kwargs: Any) -> Self:
        if cls is Holder:
            raise TypeError("Holder is a base class; use holder_class(name)")
        obj = object.__new__(cls)
        obj.args = args
        obj.kwargs = dict(kwargs)
        return obj

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        # Calling the class (REDUCE) passes the same arguments as __new__ got; already recorded.
        pass

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def append(self, item: Any) -> None:
        if self.list_items is None:
            self.list_items = []
        self.list_items.append(item)

    def extend(self, items: Iterable[Any]) -> None:
        for item in items:
            self.append(item)

    def __setitem__(self, key: Any, value: Any) -> None:
        if self.dict_items is None:
            self.dict_items = {}
        self.dict_items[key] = value

    def __repr__(self) -> str:
        return f"<Holder for {self.qualified_name}>"


def holder_class(qualified_name: str) -> type[Holder]:
    """A fresh :class:`Holder` subclass standing for the global ``qualified_name``
    (``"module.Name"``); ``isinstance(x, holder_class(n))`` is true only for its own objects."""
    short = qualified_name.rsplit(".", 1)[-1] or "Holder"
    return _ReadOnlyClass(
        short,
        (Holder,),
        {"qualified_name": qualified_name, "__qualname__": f"Holder[{qualified_name}]",
         "__module__": __name__},
    )


class AllowList(Mapping):
    """An allow-list: the fixed entries, plus a holder class for every global whose module is one
    of ``holder_modules`` or below it (``"chumpy"`` covers ``chumpy.ch.Ch``,
    ``chumpy.reordering.transpose``, ...). Holder classes are made on first use and reused within
    this object, so use one AllowList per load to keep files apart."""

    def __init__(self, fixed: Mapping[tuple[str, str], object],
                 holder_modules: Iterable[str] = ()):
        self._fixed = dict(fixed)
        self._prefixes = tuple(holder_modules)
        self._holders: dict[tuple[str, str], type[Holder]] = {}

    def _is_held(self, module: str) -> bool:
        return any(module == p or module.startswith(p + ".") for p in self._prefixes)

    def __getitem__(self, key: tuple[str, str]) -> object:
        if key in self._fixed:
            return self._fixed[key]
        module, name = key
        if not self._is_held(module) or not name or not name.isidentifier():
            raise KeyError(key)
        if key not in self._holders:
            self._holders[key] = holder_class(f"{module}.{name}")
        return self._holders[key]

    def __iter__(self) -> Iterator[tuple[str, str]]:
        # The prefix entries are unbounded; iterate what is known so far.
        yield from self._fixed
        yield from (k for k in self._holders if k not in self._fixed)

    def __len__(self) -> int:
        return len(self._fixed) + sum(k not in self._fixed for k in self._holders)

    def __contains__(self, key: object) -> bool:
        try:
            self[key]  # type: ignore[index]
        except (KeyError, TypeError, ValueError):
            return False
        return True


# --------------------------------------------------------------------------------------------
# Standard allow-list entries
# --------------------------------------------------------------------------------------------

def _numpy_globals() -> dict[tuple[str, str], object]:
    # Take the functions from NumPy's own reducers, so that the entries are right for the
    # installed NumPy whether it calls its core ``numpy.core`` (1.x) or ``numpy._core`` (2.x);
    # both spellings are listed since files come from either.
    array = np.zeros(1)
    reconstruct = array.__reduce__()[0]  # multiarray._reconstruct(subtype, shape, dtype)
    frombuffer = array.__reduce_ex__(5)[0]  # numeric._frombuffer: pickle protocol 5 arrays
    scalar = np.float32(0).__reduce__()[0]  # multiarray.scalar(dtype, raw bytes)
    entries: dict[tuple[str, str], object] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
        # Python 3 writes ``bytes`` in protocol < 3 as _codecs.encode(str, "latin1"), and empty
        # ``bytes`` (the data of an empty array) as builtins.bytes().
        ("_codecs", "encode"): _codecs.encode,
        ("builtins", "bytes"): bytes,
        ("collections", "OrderedDict"): collections.OrderedDict,
    }
    for core in ("numpy.core", "numpy._core"):
        entries[(f"{core}.multiarray", "_reconstruct")] = reconstruct
        entries[(f"{core}.multiarray", "scalar")] = scalar
        entries[(f"{core}.numeric", "_frombuffer")] = frombuffer
    return entries


#: Globals needed to unpickle NumPy arrays, dtypes and scalars written by NumPy 1.x or 2.x, with
#: pickle protocols 0–5 and from Python 2 (load those with ``encoding="latin1"``).
NUMPY_GLOBALS: dict[tuple[str, str], object] = _numpy_globals()


def _object_reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """Safe stand-in for ``copyreg._reconstructor`` (how protocols 0 and 1 rebuild instances of
    ordinary classes): only ``base is object`` with a Holder class is accepted, so a file cannot
    use it to call an arbitrary base class's ``__new__``/``__init__``."""
    if not (isinstance(cls, type) and issubclass(cls, Holder) and base is object and state is None):
        raise InputError(
            f"refusing copyreg._reconstructor({getattr(cls, '__qualname__', type(cls).__name__)}, "
            f"{getattr(base, '__qualname__', type(base).__name__)}, ...): only plain data is allowed")
    return cls.__new__(cls)


#: Plain-data builtins that pickles (Python 2's in particular: ``__builtin__.set``) call by name,
#: and a safe ``copyreg._reconstructor`` for protocol 0/1 instances of holder classes.
PY_GLOBALS: dict[tuple[str, str], object] = {
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "bytearray"): bytearray,
    ("builtins", "complex"): complex,
    ("builtins", "object"): object,
    ("copyreg", "_reconstructor"): _object_reconstructor,
}


class _Wrapped:
    """A fresh callable around an allowed Python function, so ``BUILD`` on it (which sets
    attributes) cannot change the real function for later callers."""

    __slots__ = ("_func",)

    def __init__(self, func: Callable[..., Any]):
        self._func = func

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self._func(*args, **kwargs)

    def __repr__(self) -> str:
        return f"<allowed {self._func.__module__}.{self._func.__qualname__}>"


# --------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------

def _python3_name(module: str, name: str) -> tuple[str, str]:
    """Python-2 module/name → Python-3, as ``pickle.Unpickler(fix_imports=True)`` maps them."""
    if (module, name) in _compat_pickle.NAME_MAPPING:
        return _compat_pickle.NAME_MAPPING[(module, name)]
    return _compat_pickle.IMPORT_MAPPING.get(module, module), name


class _RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` whose globals come from an allow-list only."""

    def __init__(self, file: io.BufferedIOBase, allowed: Mapping[tuple[str, str], object],
                 source: str, encoding: str):
        super().__init__(file, fix_imports=True, encoding=encoding, errors="strict")
        self._allowed = allowed
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        # Called for GLOBAL, STACK_GLOBAL, INST, OBJ and extension-code opcodes alike; nothing is
        # imported here, so a refused name has had no chance to run.
        key = _python3_name(module, name)
        try:
            value = self._allowed[key]
        except (KeyError, TypeError):
            # Name the global as Python 3 knows it: Python 3 itself writes some names in their
            # Python-2 spelling at protocols < 3 (subprocess.Popen as commands.Popen).
            raise RefusedGlobal(f"refusing to load {key[0]}.{key[1]} from {self._source}: "
                                "only plain data is allowed") from None
        if isinstance(value, types.FunctionType):
            return _Wrapped(value)
        return value


# Errors the unpickler (and the data constructors it calls) raise on damaged input. InputError
# subclasses ValueError and is re-raised before this tuple is consulted.
_CORRUPT = (pickle.UnpicklingError, EOFError, ValueError, TypeError, KeyError, IndexError,
            AttributeError, OverflowError, MemoryError, RecursionError, struct.error)


def safe_load(
    path_or_bytes: str | os.PathLike | bytes | bytearray | memoryview,
    allowed: Mapping[tuple[str, str], object],
    encoding: str = "ASCII",
    persistent_load: Callable[[Any], Any] | None = None,
    *,
    name: str | None = None,
) -> object:
    """Unpickle a file (or bytes) resolving globals through ``allowed`` only.

    path_or_bytes: a file path, or the pickle's bytes. allowed: ``{(module, name): object}``,
    Python-3 names (Python-2 names in the file are mapped first); e.g. ``NUMPY_GLOBALS`` or an
    :class:`AllowList`. encoding: how Python-2 ``str`` objects are decoded (``"latin1"`` for
    Python-2 pickles holding NumPy arrays, ``"bytes"`` to keep them as bytes).
    persistent_load: handler for persistent ids (e.g. a checkpoint's out-of-band tensors); without
    one such a file is refused as corrupt. name: how the source is named in messages (default:
    the path, or ``"<bytes>"``).

    Raises InputError (one line): file missing or unreadable; not a valid pickle (truncated or
    corrupt); a Python-2 string that ``encoding`` cannot decode; :class:`RefusedGlobal` for a
    global not in ``allowed``.
    """
    if isinstance(path_or_bytes, (bytes, bytearray, memoryview)):
        source = name or "<bytes>"
        return _load(io.BytesIO(bytes(path_or_bytes)), allowed, source, encoding, persistent_load)
    path = Path(path_or_bytes)
    source = name or str(path)
    if not path.exists():
        raise InputError(f"{source} does not exist")
    if not path.is_file():
        raise InputError(f"{source} is not a file")
    try:
        with open(path, "rb") as stream:
            return _load(stream, allowed, source, encoding, persistent_load)
    except InputError:
        raise
    except OSError as e:
        raise InputError(f"{source} cannot be read ({e.strerror or e})") from None


def _load(stream: io.BufferedIOBase, allowed: Mapping[tuple[str, str], object], source: str,
          encoding: str, persistent_load: Callable[[Any], Any] | None) -> object:
    """Run the restricted unpickler on ``stream``; every failure becomes a one-line InputError."""
    unpickler = _RestrictedUnpickler(stream, allowed, source, encoding)
    if persistent_load is not None:
        unpickler.persistent_load = persistent_load  # type: ignore[method-assign]
    try:
        return unpickler.load()
    except InputError:
        raise
    except UnicodeDecodeError as e:
        if encoding.lower().replace("-", "") in ("latin1", "bytes"):
            raise InputError(f"{source} is not a valid pickle (truncated or corrupt: "
                             f"undecodable text, {e.reason})") from None
        raise InputError(
            f"{source}: a Python 2 string cannot be decoded as {encoding} ({e.reason}); "
            "load it with encoding='latin1'") from None
    except _CORRUPT as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        if len(reason) > _MAX_REASON:
            reason = reason[: _MAX_REASON - 3] + "..."
        raise InputError(
            f"{source} is not a valid pickle (truncated or corrupt: {reason})") from None
