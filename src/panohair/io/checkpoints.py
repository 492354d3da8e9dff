"""Checkpoints: safetensors + JSON sidecar, written atomically, verified on load, never unpickled.

A checkpoint is a pair of files:

- ``NAME.safetensors``: the tensors (contiguous, CPU, any safetensors dtype), written by
  ``safetensors``; nothing in it is ever executed or unpickled on load.
- ``NAME.json``: the sidecar, an object with ``format`` (``"panohair-checkpoint"``),
  ``format_version`` (1), ``file`` (the tensor file's name), ``size_bytes`` and ``sha256`` of the
  tensor file, ``tensors`` ({key: {"shape": [...], "dtype": "float32"}}, keys sorted) and
  ``meta`` (the caller's JSON object: configs, iteration counters, optimizer/RNG descriptions).

Writing (:func:`save_checkpoint`): both files are first written completely to temporary files
beside their destinations (flushed and fsync'ed); only then is the old sidecar removed, the tensor
file renamed into place and, last, the sidecar renamed into place. A failure while writing leaves
the previous checkpoint untouched and no temporary files; a crash between the final renames leaves
a tensor file without a sidecar, which :func:`load_checkpoint` reports as incomplete. So a present
sidecar whose hash matches means a complete, consistent pair.

Loading (:func:`load_checkpoint`) checks, in order: the tensor file exists and is structurally a
safetensors file of the right length (not truncated), the sidecar exists, is JSON, has the right
format and version, the SHA-256 matches, and the stored key/shape/dtype list equals the file's.
Every failure is a one-line :class:`~panohair.errors.InputError` naming the file and the problem.

Exact resume: :func:`optimizer_state_to_tensors` / :func:`optimizer_state_from_tensors` split a
``torch.optim`` optimizer's state into tensors (per-parameter state, ``step`` tensors included,
bit-exact) and JSON (hyper-parameters); :func:`rng_state_to_tensors` /
:func:`rng_state_from_tensors` do the same for ``torch.Generator`` objects and the global torch
(and CUDA, when in use) RNGs. Merge their tensors with the model's (distinct key prefixes) and
their meta into the checkpoint's meta.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
from collections.abc import Mapping
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file as _st_load_file
from safetensors.torch import save_file as _st_save_file
from torch import Tensor, nn

from panohair.errors import InputError
from panohair.io.atomic import atomic_path

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "checkpoint_paths",
    "load_checkpoint",
    "load_state_strict",
    "optimizer_state_from_tensors",
    "optimizer_state_to_tensors",
    "rng_state_from_tensors",
    "rng_state_to_tensors",
    "save_checkpoint",
]

FORMAT = "panohair-checkpoint"
FORMAT_VERSION = 1

_SUFFIX = ".safetensors"
_HASH_CHUNK = 1 << 20
#: Largest safetensors header we accept (the library's own limit is 100 MB).
_MAX_HEADER = 100_000_000
_SHOW = 5  # keys listed per category in error messages


# --------------------------------------------------------------------------------------------
# Paths, JSON validation, hashing
# --------------------------------------------------------------------------------------------

def checkpoint_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """(tensor file, sidecar) for ``path``.

    ``x.safetensors`` → (``x.safetensors``, ``x.json``); ``x.json`` names the same pair; any other
    name gets ``.safetensors`` appended (``run/step100`` → ``run/step100.safetensors``,
    ``run/step100.json``).
    """
    p = Path(path)
    if not p.name:
        raise InputError(f"checkpoint path {str(path)!r} names no file")
    if p.suffix == ".json":
        p = p.with_suffix(_SUFFIX)
    elif p.suffix != _SUFFIX:
        p = p.with_name(p.name + _SUFFIX)
    return p, p.with_suffix(".json")


def _check_json(value: Any, where: str = "meta") -> None:
    """Raise TypeError unless ``value`` is made of plain JSON types only.

    Allowed: dict with str keys, list, str, int, finite float, bool, None. Tuples, NumPy/torch
    scalars, NaN/inf and everything else are refused (they would not come back unchanged).
    """
    if value is None or isinstance(value, (bool, str)):
        return
    if isinstance(value, int) and type(value) in (int, bool):
        return
    if type(value) is float:
        if not math.isfinite(value):
            raise TypeError(f"{where}: non-finite float {value!r} is not valid JSON")
        return
    if type(value) is list:
        for i, v in enumerate(value):
            _check_json(v, f"{where}[{i}]")
        return
    if type(value) is dict:
        for k, v in value.items():
            if type(k) is not str:
                raise TypeError(f"{where}: key {k!r} is {type(k).__name__}, JSON keys must be str")
            _check_json(v, f"{where}[{k!r}]")
        return
    hint = " (use a list)" if isinstance(value, tuple) else ""
    raise TypeError(f"{where}: {type(value).__name__} is not a plain JSON type{hint}")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def _dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def _tensor_list(tensors: Mapping[str, Tensor]) -> dict[str, dict[str, Any]]:
    return {k: {"shape": list(tensors[k].shape), "dtype": _dtype_name(tensors[k].dtype)}
            for k in sorted(tensors)}


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    try:  # best effort: not every platform/file system allows opening a directory
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _prepare_tensors(tensors: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Detached, contiguous CPU tensors; storage shared between entries is copied apart
    (safetensors refuses aliased tensors)."""
    if not isinstance(tensors, Mapping):
        raise TypeError(f"tensors must be a dict[str, Tensor], got {type(tensors).__name__}")
    out: dict[str, Tensor] = {}
    seen: set[tuple[int, int]] = set()
    for k, t in tensors.items():
        if type(k) is not str:
            raise TypeError(f"tensor key {k!r} is {type(k).__name__}, must be str")
        if not isinstance(t, Tensor):
            raise TypeError(f"tensors[{k!r}] is {type(t).__name__}, not a torch.Tensor")
        if t.layout != torch.strided:
            raise TypeError(f"tensors[{k!r}] has layout {t.layout}; only dense tensors are stored")
        c = t.detach().to("cpu").contiguous()
        if c.numel() > 0:
            st = c.untyped_storage()
            key = (st.data_ptr(), st.nbytes())
            if key in seen or c.storage_offset() != 0 or c.nbytes != st.nbytes():
                c = c.clone()
                key = (c.untyped_storage().data_ptr(), c.untyped_storage().nbytes())
            seen.add(key)
        out[k] = c
    return out


# --------------------------------------------------------------------------------------------
# Save / load
# --------------------------------------------------------------------------------------------

def save_checkpoint(path: str | os.PathLike, tensors: Mapping[str, Tensor], meta: dict) -> Path:
    """Write a checkpoint pair atomically; return the tensor file's path.

    path: destination (``.safetensors`` appended when missing, see :func:`checkpoint_paths`);
    tensors: {key: Tensor of any shape and safetensors dtype, any device} (stored detached,
    contiguous, on CPU; values are bit-exact); meta: JSON object of plain JSON types only
    (TypeError otherwise, raised before anything is written).
    The sidecar ``path.with_suffix('.json')`` is renamed into place last (see module docstring).
    """
    if type(meta) is not dict:
        raise TypeError(f"meta must be a dict, got {type(meta).__name__}")
    _check_json(meta)
    prepared = _prepare_tensors(tensors)
    st_path, json_path = checkpoint_paths(path)

    with ExitStack() as stack:
        # ExitStack exits in reverse order: the tensor file is renamed first, the sidecar last.
        # On any exception both temporary files are deleted and nothing is renamed.
        tmp_json = stack.enter_context(atomic_path(json_path))
        tmp_st = stack.enter_context(atomic_path(st_path))
        _st_save_file(prepared, str(tmp_st), metadata={"format": "pt"})
        _fsync(tmp_st)
        sidecar = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "file": st_path.name,
            "size_bytes": tmp_st.stat().st_size,
            "sha256": _sha256(tmp_st),
            "tensors": _tensor_list(prepared),
            "meta": meta,
        }
        text = json.dumps(sidecar, indent=1, allow_nan=False, ensure_ascii=False) + "\n"
        with open(tmp_json, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        # The old pair is about to be replaced: drop its sidecar first, so that a crash between
        # the two renames leaves "sidecar missing" rather than an old sidecar beside new tensors.
        json_path.unlink(missing_ok=True)
    _fsync_dir(st_path.parent)
    return st_path


def _check_safetensors_structure(st_path: Path) -> None:
    """Validate the safetensors framing: 8-byte header length, JSON header, exact data length."""
    size = st_path.stat().st_size
    name = f"checkpoint {st_path}"
    if size < 8:
        raise InputError(f"{name}: not a safetensors file ({size} bytes, truncated or empty)")
    with open(st_path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        if n > _MAX_HEADER:
            raise InputError(f"{name}: not a safetensors file (implausible header length {n})")
        if 8 + n > size:
            raise InputError(f"{name}: truncated or not a safetensors file (header of {n} bytes "
                             f"but the file has {size} bytes)")
        raw = f.read(n)
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise InputError(f"{name}: not a safetensors file (header is not JSON)") from None
    if not isinstance(header, dict):
        raise InputError(f"{name}: not a safetensors file (header is not a JSON object)")
    end = 0
    for key, info in header.items():
        if key == "__metadata__":
            continue
        offsets = info.get("data_offsets") if isinstance(info, dict) else None
        if (not isinstance(offsets, list) or len(offsets) != 2
                or not all(type(o) is int for o in offsets)):
            raise InputError(f"{name}: corrupt safetensors header (entry {key!r})")
        end = max(end, offsets[1])
    expected = 8 + n + end
    if size < expected:
        raise InputError(f"{name}: truncated (expected {expected} bytes, found {size})")
    if size > expected:
        raise InputError(f"{name}: corrupt ({size - expected} unexpected bytes after the data)")


def _read_sidecar(json_path: Path, st_path: Path) -> dict:
    name = f"checkpoint sidecar {json_path}"
    if not json_path.is_file():
        raise InputError(f"checkpoint {st_path}: sidecar {json_path.name} is missing "
                         "(incomplete or interrupted save)")
    try:
        side = json.loads(json_path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError(f"{name}: not valid JSON (not UTF-8 text)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{name}: not valid JSON ({exc.msg} at line {exc.lineno} "
                         f"column {exc.colno})") from None
    if not isinstance(side, dict):
        raise InputError(f"{name}: not a JSON object")
    if side.get("format") != FORMAT:
        raise InputError(f"{name}: wrong format {side.get('format')!r}, expected {FORMAT!r}")
    version = side.get("format_version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise InputError(f"{name}: unsupported format_version {version!r} "
                         f"(this version reads {FORMAT_VERSION})")
    sha = side.get("sha256")
    if not isinstance(sha, str) or len(sha) != 64:
        raise InputError(f"{name}: missing or malformed 'sha256'")
    if not isinstance(side.get("tensors"), dict):
        raise InputError(f"{name}: missing or malformed 'tensors' list")
    if not isinstance(side.get("meta"), dict):
        raise InputError(f"{name}: missing or malformed 'meta'")
    return side


def _describe_diff(expected: dict, found: dict) -> str:
    missing = [k for k in expected if k not in found]
    unexpected = [k for k in found if k not in expected]
    differ = [k for k in expected if k in found and expected[k] != found[k]]
    parts = []
    for label, keys in (("listed but absent", missing), ("present but not listed", unexpected)):
        if keys:
            parts.append(f"{len(keys)} {label} ({', '.join(keys[:_SHOW])}"
                         f"{', ...' if len(keys) > _SHOW else ''})")
    if differ:
        shown = "; ".join(
            f"{k}: sidecar {tuple(expected[k].get('shape', ()))} {expected[k].get('dtype')} vs "
            f"file {tuple(found[k]['shape'])} {found[k]['dtype']}"
            if isinstance(expected[k], dict) else f"{k}: malformed entry"
            for k in differ[:_SHOW])
        parts.append(f"{len(differ)} differ ({shown}{'; ...' if len(differ) > _SHOW else ''})")
    return ", ".join(parts)


def load_checkpoint(
    path: str | os.PathLike, device: str | torch.device = "cpu"
) -> tuple[dict[str, Tensor], dict]:
    """Read and verify a checkpoint pair written by :func:`save_checkpoint`.

    path: the ``.safetensors`` file, its ``.json`` sidecar or the name without suffix;
    device: where the returned tensors live. Returns (tensors {key: Tensor}, meta dict), both
    exactly as saved. Raises a one-line InputError naming the file for: missing file, not a
    safetensors file, truncated/corrupt bytes, missing or malformed sidecar, wrong format or
    version, SHA-256 mismatch, key/shape/dtype list mismatch. Never unpickles anything.
    """
    st_path, json_path = checkpoint_paths(path)
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise InputError(f"invalid device {device!r} for loading checkpoint {st_path}") from None
    if not st_path.exists():
        raise InputError(f"checkpoint {st_path}: file not found")
    if not st_path.is_file():
        raise InputError(f"checkpoint {st_path}: not a regular file")
    try:
        _check_safetensors_structure(st_path)
        side = _read_sidecar(json_path, st_path)
        digest = _sha256(st_path)
    except OSError as exc:
        raise InputError(f"checkpoint {st_path}: cannot read ({exc.strerror or exc})") from None
    if digest != side["sha256"]:
        raise InputError(f"checkpoint {st_path}: SHA-256 mismatch with {json_path.name} "
                         "(file corrupt, truncated or replaced)")
    try:
        tensors = _st_load_file(str(st_path), device="cpu")
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise InputError(f"checkpoint {st_path}: cannot read tensors ({msg})") from None
    found = _tensor_list(tensors)
    if found != side["tensors"]:
        diff = _describe_diff(side["tensors"], found)
        raise InputError(f"checkpoint {st_path}: tensor list does not match {json_path.name}: "
                         f"{diff or 'entries differ'}")
    if dev.type != "cpu":
        tensors = {k: v.to(dev) for k, v in tensors.items()}
    return tensors, side["meta"]


# --------------------------------------------------------------------------------------------
# Modules
# --------------------------------------------------------------------------------------------

def _fmt_keys(keys: list[str]) -> str:
    return ", ".join(keys[:_SHOW]) + (", ..." if len(keys) > _SHOW else "")


def load_state_strict(
    module: nn.Module, tensors: Mapping[str, Tensor], prefix: str = "", source: str | None = None
) -> None:
    """Load ``tensors[prefix + key]`` into ``module`` for every key of its state_dict, strictly.

    Keys of ``tensors`` not starting with ``prefix`` are ignored (they belong to other parts of
    the checkpoint, e.g. ``optimizer.``); among those that do, every key, shape and dtype must
    match ``module.state_dict()`` exactly. Otherwise a one-line InputError lists the first few
    missing, unexpected and mismatched keys (``source``, e.g. the checkpoint path, names where
    they came from). Then ``module.load_state_dict(..., strict=True)`` copies them (onto the
    module's device).
    """
    expected = module.state_dict()
    sub = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    missing = [k for k in expected if k not in sub]
    unexpected = [k for k in sub if k not in expected]
    mismatched = [
        f"{k}: checkpoint {tuple(sub[k].shape)} {_dtype_name(sub[k].dtype)} vs module "
        f"{tuple(expected[k].shape)} {_dtype_name(expected[k].dtype)}"
        for k in expected
        if k in sub and (sub[k].shape != expected[k].shape or sub[k].dtype != expected[k].dtype)
    ]
    if missing or unexpected or mismatched:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing ({_fmt_keys([prefix + k for k in missing])})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected "
                         f"({_fmt_keys([prefix + k for k in unexpected])})")
        if mismatched:
            parts.append(f"{len(mismatched)} mismatched ({'; '.join(mismatched[:_SHOW])}"
                         f"{'; ...' if len(mismatched) > _SHOW else ''})")
        where = f" from {source}" if source else ""
        raise InputError(f"state{where} does not fit {type(module).__name__}: " + ", ".join(parts))
    module.load_state_dict(sub, strict=True)


# --------------------------------------------------------------------------------------------
# Optimizers
# --------------------------------------------------------------------------------------------

_TENSOR_REF = "__tensor__"


def _split_value(value: Any, key: str, tensors: dict[str, Tensor]) -> Any:
    """A JSON-able stand-in for ``value``; tensors go into ``tensors[key]``."""
    if isinstance(value, Tensor):
        tensors[key] = value.detach().to("cpu").clone().contiguous()
        return {_TENSOR_REF: key}
    if isinstance(value, tuple):
        return {"__tuple__": [_split_value(v, f"{key}.{i}", tensors) for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_split_value(v, f"{key}.{i}", tensors) for i, v in enumerate(value)]
    _check_json(value, key)
    return value


def _join_value(value: Any, tensors: Mapping[str, Tensor], used: set[str]) -> Any:
    if isinstance(value, dict) and set(value) == {_TENSOR_REF}:
        key = value[_TENSOR_REF]
        if key not in tensors:
            raise InputError(f"optimizer state: tensor {key!r} is missing from the checkpoint")
        used.add(key)
        # A copy: load_state_dict keeps same-device tensors as they are, and the optimizer
        # updates its state in place, which must not alter the caller's checkpoint tensors.
        return tensors[key].clone()
    if isinstance(value, dict) and set(value) == {"__tuple__"}:
        return tuple(_join_value(v, tensors, used) for v in value["__tuple__"])
    if isinstance(value, list):
        return [_join_value(v, tensors, used) for v in value]
    return value


def optimizer_state_to_tensors(
    optimizer: torch.optim.Optimizer, prefix: str = "optimizer."
) -> tuple[dict[str, Tensor], dict]:
    """Split ``optimizer.state_dict()`` into tensors and JSON, losslessly.

    Returns (tensors, meta): tensors ``{prefix}state.{param index}.{name}`` (e.g. Adam's
    ``exp_avg``, ``exp_avg_sq``, ``max_exp_avg_sq`` and the ``step`` tensor; copies on CPU,
    bit-exact) and ``{prefix}group.{i}.{name}`` for tensor-valued hyper-parameters; meta (plain
    JSON) holds the optimizer class, param_groups (hyper-parameters and parameter indices; tuples
    such as Adam's ``betas`` are tagged so they come back as tuples) and the non-tensor state
    entries (e.g. a ``None`` momentum buffer). Works for optimizers whose state values are
    tensors, tuples/lists of them, or JSON scalars (Adam, AdamW, SGD, RMSprop, ...).
    """
    sd = optimizer.state_dict()
    tensors: dict[str, Tensor] = {}
    state = {str(idx): {name: _split_value(v, f"{prefix}state.{idx}.{name}", tensors)
                        for name, v in entries.items()}
             for idx, entries in sd["state"].items()}
    groups = [{name: _split_value(v, f"{prefix}group.{i}.{name}", tensors)
               for name, v in group.items()}
              for i, group in enumerate(sd["param_groups"])]
    meta = {"class": type(optimizer).__name__, "prefix": prefix,
            "param_groups": groups, "state": state}
    return tensors, meta


def optimizer_state_from_tensors(
    optimizer: torch.optim.Optimizer, tensors: Mapping[str, Tensor], meta: dict
) -> None:
    """Restore what :func:`optimizer_state_to_tensors` saved into ``optimizer`` (same class and
    the same parameter groups of the same sizes, in the same order).

    The optimizer then continues exactly as the saved one would have (``load_state_dict`` moves
    state to the parameters' device; ``step`` tensors keep their dtype). Raises a one-line
    InputError on a class, group or tensor mismatch.
    """
    if not isinstance(meta, dict) or not {"class", "param_groups", "state"} <= set(meta):
        raise InputError("optimizer state: checkpoint meta lacks 'class', 'param_groups' "
                         "or 'state'")
    if meta["class"] != type(optimizer).__name__:
        raise InputError(f"optimizer state: checkpoint holds {meta['class']} state but the "
                         f"optimizer is {type(optimizer).__name__}")
    ours = optimizer.param_groups
    theirs = meta["param_groups"]
    if len(theirs) != len(ours):
        raise InputError(f"optimizer state: checkpoint has {len(theirs)} parameter groups, "
                         f"the optimizer {len(ours)}")
    for i, (g_ours, g_theirs) in enumerate(zip(ours, theirs)):
        n = len(g_theirs.get("params", []))
        if n != len(g_ours["params"]):
            raise InputError(f"optimizer state: group {i} has {n} parameters in the checkpoint, "
                             f"{len(g_ours['params'])} in the optimizer")
    used: set[str] = set()
    try:
        state = {int(idx): {name: _join_value(v, tensors, used) for name, v in entries.items()}
                 for idx, entries in meta["state"].items()}
    except ValueError as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"optimizer state: malformed parameter index ({exc})") from None
    groups = [{name: _join_value(v, tensors, used) for name, v in g.items()} for g in theirs]
    prefix = meta.get("prefix")
    if isinstance(prefix, str) and prefix:
        extra = sorted(k for k in tensors if k.startswith(prefix) and k not in used)
        if extra:
            raise InputError(f"optimizer state: {len(extra)} tensors not described by the "
                             f"checkpoint meta ({_fmt_keys(extra)})")
    # Hyper-parameters go through optimizer's own validation; the shapes must fit the params.
    flat_params = [p for g in ours for p in g["params"]]
    for idx, entries in state.items():
        if not 0 <= idx < len(flat_params):
            raise InputError(f"optimizer state: parameter index {idx} out of range")
        p = flat_params[idx]
        for name, v in entries.items():
            if isinstance(v, Tensor) and v.ndim > 0 and v.shape != p.shape:
                raise InputError(f"optimizer state: {name} of parameter {idx} has shape "
                                 f"{tuple(v.shape)}, the parameter {tuple(p.shape)}")
    try:
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    except (ValueError, KeyError, RuntimeError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise InputError(f"optimizer state does not fit the optimizer ({msg})") from None


# --------------------------------------------------------------------------------------------
# Random number generators
# --------------------------------------------------------------------------------------------

def rng_state_to_tensors(
    generators: Mapping[str, torch.Generator] | None = None,
    prefix: str = "rng.",
    include_global: bool = True,
) -> dict[str, Tensor]:
    """RNG states as uint8 tensors (1-D, CPU).

    Keys: ``{prefix}gen.{name}`` for each ``generators[name]`` (``Generator.get_state()``; CPU or
    CUDA generators alike), and, when ``include_global``, ``{prefix}torch`` for the global CPU
    RNG (``torch.get_rng_state()``) plus ``{prefix}cuda.{i}`` for each CUDA device's global RNG
    when CUDA has been initialised in this process.
    """
    out: dict[str, Tensor] = {}
    for name, g in (generators or {}).items():
        if not isinstance(g, torch.Generator):
            raise TypeError(f"generators[{name!r}] is {type(g).__name__}, not a torch.Generator")
        out[f"{prefix}gen.{name}"] = g.get_state().clone()
    if include_global:
        out[f"{prefix}torch"] = torch.get_rng_state().clone()
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            for i, s in enumerate(torch.cuda.get_rng_state_all()):
                out[f"{prefix}cuda.{i}"] = s.clone()
    return out


def _set_state(setter, state: Tensor, what: str) -> None:
    if not isinstance(state, Tensor) or state.dtype != torch.uint8 or state.ndim != 1:
        raise InputError(f"RNG state {what}: expected a 1-D uint8 tensor")
    try:
        setter(state.to("cpu"))
    except (RuntimeError, ValueError) as exc:
        msg = " ".join(str(exc).split())[:200]
        raise InputError(f"RNG state {what} does not fit ({msg})") from None


def rng_state_from_tensors(
    tensors: Mapping[str, Tensor],
    generators: Mapping[str, torch.Generator] | None = None,
    prefix: str = "rng.",
    restore_global: bool = True,
) -> None:
    """Restore what :func:`rng_state_to_tensors` saved.

    Every name in ``generators`` must have a saved state (InputError otherwise); saved states of
    generators not passed are ignored. With ``restore_global`` the global CPU RNG is restored
    when saved, and the CUDA RNGs of the devices present here (saved CUDA states are skipped when
    CUDA is unavailable: a CPU resume of a GPU run cannot be exact anyway).
    """
    for name, g in (generators or {}).items():
        key = f"{prefix}gen.{name}"
        if key not in tensors:
            raise InputError(f"RNG state: no saved state for generator {name!r} ({key})")
        _set_state(g.set_state, tensors[key], repr(name))
    if not restore_global:
        return
    if f"{prefix}torch" in tensors:
        _set_state(torch.set_rng_state, tensors[f"{prefix}torch"], "of the global torch RNG")
    if torch.cuda.is_available():
        for i in range(torch.cuda.device_count()):
            key = f"{prefix}cuda.{i}"
            if key in tensors:
                _set_state(lambda s, i=i: torch.cuda.set_rng_state(s, i), tensors[key],
                           f"of CUDA device {i}")
