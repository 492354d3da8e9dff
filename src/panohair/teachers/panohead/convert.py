"""Official PanoHead checkpoints → safetensors + JSON, without running any code from the file.

An official ``.pkl`` (reference/panohead.md §15) is a pickle of a dict whose ``G_ema`` entry is a
tree of *persistent objects*: each reduces to ``torch_utils.persistence._reconstruct_persistent_obj``
called with {type, version, module_src (the full Python source of the defining module),
class_name, state}. The official loader executes ``module_src``; opening an untrusted checkpoint
that way runs arbitrary code. Here:

- the file is read by :func:`panohair.io.safe_pickle.safe_load` with an exact allow-list
  (:func:`official_allow_list`): every other global is refused before anything is built;
- persistent objects become :class:`PersistentRecord` (class name, version, SHA-256 of the
  source — the source itself is dropped, never compiled), other classes of ``training.``,
  ``torch_utils.``, ``dnnlib.`` and the two torch modules of the decoder become inert holders;
- tensors are rebuilt by bounds-checked stand-ins of torch's rebuild functions; each storage is
  an embedded legacy torch file, loaded with torch's weights-only loader;
- the state dict is recovered by walking ``_parameters``/``_buffers``/``_modules`` (never calling
  module code) — exactly the official ``G_ema.state_dict()`` keys — together with the
  configuration (init kwargs, live rendering kwargs with density_noise forced to 0, the neural
  rendering resolution), and checked strictly against a rebuilt :class:`PanoHeadGenerator`.

:func:`convert_checkpoint` (``panohair convert-panohead``) writes the pair through
:func:`panohair.io.checkpoints.save_checkpoint`; :func:`load_generator` reads a converted pair
(or converts a ``.pkl`` in memory, with a warning).
"""

from __future__ import annotations

import collections
import hashlib
import io
import json
import logging
import math
import os
import pickle
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from panohair.errors import InputError
from panohair.io.checkpoints import load_checkpoint, load_state_strict, save_checkpoint
from panohair.io.safe_pickle import (
    NUMPY_GLOBALS,
    PY_GLOBALS,
    AllowList,
    Holder,
    holder_class,
    safe_load,
)
from panohair.teachers.panohead.generator import PanoHeadGenerator

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "KNOWN_CLASSES",
    "EasyDictData",
    "PersistentRecord",
    "RecoveredGenerator",
    "build_generator",
    "convert_checkpoint",
    "flatten_state",
    "generator_config",
    "load_generator",
    "official_allow_list",
    "read_official_pickle",
    "recover_generator",
    "run",
]

log = logging.getLogger(__name__)

FORMAT = "panohair-panohead"
FORMAT_VERSION = 1
#: Version of the official persistence records (torch_utils.persistence).
PERSISTENCE_VERSION = 6
ROOT_CLASS = "TriPlaneGenerator"

#: Official class names expected inside G_ema; others are reported (and hashed), not fatal.
KNOWN_CLASSES = frozenset({
    "TriPlaneGenerator", "Generator", "MappingNetwork", "FullyConnectedLayer", "SynthesisNetwork",
    "SynthesisBlock", "SynthesisLayer", "ToRGBLayer", "OSGDecoder", "ImportanceRenderer",
    "MipRayMarcher2", "RaySampler", "SuperresolutionHybrid8XDC", "Sequential", "Softplus",
})
#: Modules below which classes become inert holders (they are never imported).
HOLDER_MODULES = ("training", "torch_utils", "dnnlib")
_MAX_DEPTH = 64
_MAX_REASON = 160


def _short(text: object) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= _MAX_REASON else s[: _MAX_REASON - 3] + "..."


# --------------------------------------------------------------------------------------------
# Stand-ins for the official globals
# --------------------------------------------------------------------------------------------

class _FrozenType(type):
    """Metaclass refusing attribute changes on the class (a file's BUILD cannot alter it)."""

    def __setattr__(cls, key: str, value: Any) -> None:
        raise AttributeError(f"class {cls.__qualname__} is read-only")

    def __delattr__(cls, key: str) -> None:
        raise AttributeError(f"class {cls.__qualname__} is read-only")


class EasyDictData(dict, metaclass=_FrozenType):
    """What ``dnnlib.util.EasyDict`` becomes: a plain dict (no attribute magic)."""


class PersistentRecord:
    """A persistent object of the file: its class name, persistence version, the SHA-256 of its
    module source (the source itself is not kept) and its state (the object's ``__dict__``)."""

    __slots__ = ("class_name", "module_src_sha256", "state", "version")

    def __init__(self, class_name: str, version: int, module_src_sha256: str, state: Any):
        self.class_name = class_name
        self.version = version
        self.module_src_sha256 = module_src_sha256
        self.state = state

    def __setstate__(self, state: Any) -> None:
        raise InputError("unexpected state for a persistent object record (corrupt file)")

    def __repr__(self) -> str:
        return f"<PersistentRecord {self.class_name} v{self.version}>"


def _reconstruct_persistent_obj(meta: Any) -> PersistentRecord:
    """Stand-in for ``torch_utils.persistence._reconstruct_persistent_obj``: records, never runs."""
    if not isinstance(meta, dict):
        raise InputError(f"persistent object record is {type(meta).__name__}, not a dict")
    if meta.get("type") != "class":
        raise InputError(f"persistent object record of type {meta.get('type')!r}, expected 'class'")
    src = meta.get("module_src")
    name = meta.get("class_name")
    if not isinstance(src, str) or not isinstance(name, str) or not name.isidentifier():
        raise InputError("persistent object record lacks module_src or class_name")
    version = meta.get("version")
    if type(version) is not int:
        raise InputError(f"persistent object record {name} has version {version!r}")
    digest = hashlib.sha256(src.encode("utf-8", "surrogatepass")).hexdigest()
    return PersistentRecord(name, version, digest, meta.get("state"))


def _check_int(value: Any, what: str) -> int:
    if type(value) is not int:
        raise InputError(f"tensor record: {what} is {type(value).__name__}, not int")
    return value


def _rebuild_tensor_v2(storage: Any, storage_offset: Any, size: Any, stride: Any,
                       requires_grad: Any = False, backward_hooks: Any = None,
                       metadata: Any = None) -> Tensor:
    """Bounds-checked stand-in for ``torch._utils._rebuild_tensor_v2`` (no hooks, no metadata)."""
    if not isinstance(storage, torch.storage.TypedStorage):
        raise InputError(f"tensor record: storage is {type(storage).__name__}")
    if backward_hooks:
        raise InputError("tensor record carries backward hooks; refusing")
    if metadata:
        raise InputError("tensor record carries tensor metadata; refusing")
    if not isinstance(size, (tuple, list)) or not isinstance(stride, (tuple, list)) or len(size) != len(stride):
        raise InputError("tensor record: malformed size/stride")
    offset = _check_int(storage_offset, "offset")
    sizes = [_check_int(s, "size") for s in size]
    strides = [_check_int(s, "stride") for s in stride]
    if offset < 0 or min(sizes, default=0) < 0 or min(strides, default=0) < 0:
        raise InputError("tensor record: negative size, stride or offset")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TypedStorage deprecation
        numel = storage.size()
        dtype = storage.dtype
        untyped = storage._untyped_storage
    # torch's set_ does not check bounds: a crafted record could view memory outside the storage.
    if all(s > 0 for s in sizes):
        last = offset + sum((s - 1) * st for s, st in zip(sizes, strides))
        if last >= numel:
            raise InputError(f"tensor record: view of {tuple(sizes)} at offset {offset} exceeds its "
                             f"storage of {numel} elements")
    t = torch.empty((0,), dtype=dtype, device="cpu")
    return t.set_(untyped, offset, tuple(sizes), tuple(strides))


def _rebuild_parameter(data: Any, requires_grad: Any = False, backward_hooks: Any = None) -> Tensor:
    """Stand-in for ``torch._utils._rebuild_parameter``: the plain tensor (no hooks)."""
    if not isinstance(data, Tensor):
        raise InputError(f"parameter record holds {type(data).__name__}, not a tensor")
    if backward_hooks:
        raise InputError("parameter record carries backward hooks; refusing")
    return data


def _rebuild_parameter_with_state(data: Any, requires_grad: Any = False, backward_hooks: Any = None,
                                  state: Any = None) -> Tensor:
    return _rebuild_parameter(data, requires_grad, backward_hooks)


def _load_from_bytes(data: Any) -> torch.storage.TypedStorage:
    """Stand-in for ``torch.storage._load_from_bytes``: the embedded (legacy-format) torch file
    of one storage, read with torch's weights-only loader on the CPU."""
    if not isinstance(data, (bytes, bytearray)):
        raise InputError(f"storage record holds {type(data).__name__}, not bytes")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            obj = torch.load(io.BytesIO(bytes(data)), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, KeyError,
            AttributeError, IndexError, OSError) as exc:
        # torch's weights-only message is a paragraph; keep its one informative sentence.
        found = re.search(r"WeightsUnpickler error:\s*(.*?)\s*(Check the documentation|$)", str(exc), re.DOTALL)
        reason = _short(found.group(1) if found and found.group(1) else exc)
        raise InputError(f"embedded tensor storage refused or corrupt ({reason})") from None
    if isinstance(obj, torch.UntypedStorage):
        obj = torch.storage.TypedStorage(wrap_storage=obj, dtype=torch.uint8, _internal=True)
    if not isinstance(obj, torch.storage.TypedStorage):
        raise InputError(f"embedded tensor storage is {type(obj).__name__}, not a storage")
    return obj


def official_allow_list() -> AllowList:
    """The exact globals an official G/G_ema pickle may reference (reference §15.2), fresh per load.

    NumPy arrays/dtypes/scalars and plain builtins come from :mod:`panohair.io.safe_pickle`;
    everything under ``training.``, ``torch_utils.``, ``dnnlib.`` that is not listed is an inert
    holder class; nothing else (no ``torch.*``, ``builtins.*``, ``numpy.*`` prefixes) is allowed.
    """
    fixed: dict[tuple[str, str], object] = {}
    fixed.update(NUMPY_GLOBALS)
    fixed.update(PY_GLOBALS)
    fixed.update({
        ("collections", "OrderedDict"): collections.OrderedDict,
        ("torch_utils.persistence", "_reconstruct_persistent_obj"): _reconstruct_persistent_obj,
        ("dnnlib.util", "EasyDict"): EasyDictData,
        ("torch.nn.modules.container", "Sequential"): holder_class("torch.nn.modules.container.Sequential"),
        ("torch.nn.modules.activation", "Softplus"): holder_class("torch.nn.modules.activation.Softplus"),
        ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
        ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
        ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter_with_state,
        ("torch.storage", "_load_from_bytes"): _load_from_bytes,
    })
    return AllowList(fixed, holder_modules=HOLDER_MODULES)


# --------------------------------------------------------------------------------------------
# Recovering the state dict and the configuration
# --------------------------------------------------------------------------------------------

def _node_state(node: Any, where: str) -> Mapping:
    if isinstance(node, (PersistentRecord, Holder)):
        state = node.state
    else:
        raise InputError(f"{where or 'G_ema'} is {type(node).__name__}, not a module record")
    if not isinstance(state, Mapping):
        raise InputError(f"{where or 'G_ema'} has no module state")
    return state


def _class_name(node: Any) -> str:
    if isinstance(node, PersistentRecord):
        return node.class_name
    return type(node).qualified_name.rsplit(".", 1)[-1]


def flatten_state(root: Any, classes: dict[str, set[str]] | None = None) -> dict[str, Tensor]:
    """The state dict of a module record tree, as ``nn.Module.state_dict()`` would give it.

    Emits each non-None ``_parameters`` and ``_buffers`` entry (skipping the names in
    ``_non_persistent_buffers_set``) as prefix + name, then recurses into ``_modules`` with
    prefix + child + '.'. Never calls module code. ``classes``, when given, collects
    {class name: module-source hashes} of the visited nodes ("" for non-persistent classes).
    """
    out: dict[str, Tensor] = {}
    seen: set[int] = set()

    def visit(node: Any, prefix: str, depth: int) -> None:
        where = prefix[:-1]
        if depth > _MAX_DEPTH:
            raise InputError(f"module tree deeper than {_MAX_DEPTH} levels at {where}")
        if id(node) in seen:
            raise InputError(f"module {where or 'G_ema'} appears twice in the tree (corrupt file)")
        seen.add(id(node))
        state = _node_state(node, where)
        if classes is not None:
            h = node.module_src_sha256 if isinstance(node, PersistentRecord) else ""
            classes.setdefault(_class_name(node), set()).add(h)
        skip = state.get("_non_persistent_buffers_set") or set()
        for group in ("_parameters", "_buffers"):
            entries = state.get(group) or {}
            if not isinstance(entries, Mapping):
                raise InputError(f"{where or 'G_ema'}: {group} is not a mapping")
            for name, value in entries.items():
                if not isinstance(name, str):
                    raise InputError(f"{where or 'G_ema'}: {group} name {name!r} is not a string")
                if value is None or (group == "_buffers" and name in skip):
                    continue
                if not isinstance(value, Tensor):
                    raise InputError(f"{prefix}{name} is {type(value).__name__}, not a tensor")
                out[prefix + name] = value
        children = state.get("_modules") or {}
        if not isinstance(children, Mapping):
            raise InputError(f"{where or 'G_ema'}: _modules is not a mapping")
        for name, child in children.items():
            if not isinstance(name, str):
                raise InputError(f"{where or 'G_ema'}: module name {name!r} is not a string")
            if child is not None:
                visit(child, f"{prefix}{name}.", depth + 1)

    visit(root, "", 0)
    return out


def _plain(value: Any, where: str) -> Any:
    """A JSON-ready copy of configuration values (EasyDicts, tuples, NumPy scalars converted)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or type(value) is int:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise InputError(f"{where}: non-finite value {value!r}")
        return float(value)
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise InputError(f"{where}: key {k!r} is not a string")
            out[k] = _plain(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise InputError(f"{where}: unsupported value of type {type(value).__name__}")


@dataclass
class RecoveredGenerator:
    """What a checkpoint yields: G_ema's state dict and configuration, and an audit of classes."""

    state: dict[str, Tensor]
    init_kwargs: dict[str, Any]
    rendering_kwargs: dict[str, Any]
    neural_rendering_resolution: int
    classes: dict[str, list[str]] = field(default_factory=dict)
    unknown_classes: list[str] = field(default_factory=list)


def recover_generator(data: Any, source: str = "checkpoint") -> RecoveredGenerator:
    """G_ema's state dict and configuration from an unpickled official file (see module doc)."""
    if not isinstance(data, Mapping):
        raise InputError(f"{source}: not a PanoHead checkpoint (top level is {type(data).__name__}, not a dict)")
    if "G_ema" not in data:
        raise InputError(f"{source}: not a PanoHead checkpoint (no G_ema entry; found "
                         f"{', '.join(sorted(map(str, data))[:6]) or 'nothing'})")
    root = data["G_ema"]
    if not isinstance(root, PersistentRecord) or root.class_name != ROOT_CLASS:
        found = root.class_name if isinstance(root, PersistentRecord) else type(root).__name__
        raise InputError(f"{source}: G_ema is {found}, expected a persistent {ROOT_CLASS}")
    if root.version != PERSISTENCE_VERSION:
        raise InputError(f"{source}: G_ema has persistence version {root.version}, "
                         f"expected {PERSISTENCE_VERSION}")
    state = _node_state(root, "")
    if state.get("_init_args"):
        raise InputError(f"{source}: G_ema was built with positional arguments; only keyword "
                         "arguments are supported")
    init_kwargs = _plain(state.get("_init_kwargs") or {}, "G_ema._init_kwargs")
    live = state.get("rendering_kwargs", init_kwargs.get("rendering_kwargs"))
    if live is None:
        raise InputError(f"{source}: G_ema has no rendering_kwargs")
    rendering_kwargs = _plain(live, "G_ema.rendering_kwargs")
    if "c_scale" not in rendering_kwargs:
        log.warning("%s: rendering_kwargs has no c_scale: camera conditioning is zeroed, as in PanoHead", source)
    rendering_kwargs["density_noise"] = 0.0
    nrr = _plain(state.get("neural_rendering_resolution", 64), "G_ema.neural_rendering_resolution")
    if type(nrr) is not int or nrr < 1:
        raise InputError(f"{source}: invalid neural_rendering_resolution {nrr!r}")
    classes: dict[str, set[str]] = {}
    tensors = flatten_state(root, classes)
    unknown = sorted(set(classes) - KNOWN_CLASSES)
    if unknown:
        log.warning("%s: unexpected classes in G_ema: %s", source, ", ".join(unknown))
    return RecoveredGenerator(
        state=tensors, init_kwargs=init_kwargs, rendering_kwargs=rendering_kwargs,
        neural_rendering_resolution=nrr,
        classes={k: sorted(h for h in v if h) for k, v in sorted(classes.items())},
        unknown_classes=unknown,
    )


def read_official_pickle(path: str | os.PathLike) -> RecoveredGenerator:
    """Read an official checkpoint with the restricted unpickler; see :func:`recover_generator`.

    Raises a one-line InputError for a missing/unreadable file, a truncated or corrupt pickle, a
    refused global (nothing from the file has run), or a file that is not a PanoHead checkpoint.
    """
    path = Path(path)
    data = safe_load(path, official_allow_list(), name=path.name)
    return recover_generator(data, path.name)


def _last_block(state: Mapping[str, Tensor], prefix: str) -> int | None:
    res = [int(k[len(prefix) + 1:].split(".")[0]) for k in state
           if k.startswith(prefix + "b") and k[len(prefix) + 1:].split(".")[0].isdigit()]
    return max(res) if res else None


def generator_config(rec: RecoveredGenerator) -> dict[str, Any]:
    """The JSON configuration that :func:`build_generator` turns back into the model.

    {"init_kwargs": official kwargs with the live rendering_kwargs, "neural_rendering_resolution",
    "extensions": tri-grid size/depth and the camera-offset flag, taken from the kwargs when they
    hold them and read off the state dict's shapes otherwise}.
    """
    kwargs = dict(rec.init_kwargs)
    kwargs["rendering_kwargs"] = rec.rendering_kwargs
    ext: dict[str, Any] = {}
    rk = rec.rendering_kwargs
    if "triplane_size" not in kwargs and "triplane_size" not in rk:
        size = _last_block(rec.state, "backbone.synthesis.")
        if size is not None:
            ext["triplane_size"] = size
    if "triplane_depth" not in kwargs and "triplane_depth" not in rk:
        size = ext.get("triplane_size") or kwargs.get("triplane_size") or rk.get("triplane_size", 256)
        w = rec.state.get(f"backbone.synthesis.b{size}.torgb.weight")
        if w is not None and w.ndim == 4 and w.shape[0] % 96 == 0:
            ext["triplane_depth"] = int(w.shape[0] // 96)
    if "camera_offset" not in kwargs:
        ext["camera_offset"] = any(k.startswith("t_mapping.") for k in rec.state)
    return {"init_kwargs": kwargs, "neural_rendering_resolution": rec.neural_rendering_resolution,
            "extensions": ext}


def build_generator(config: Mapping[str, Any], device: str | torch.device = "cpu") -> PanoHeadGenerator:
    """A :class:`PanoHeadGenerator` (eval mode, random weights) from :func:`generator_config`'s dict."""
    try:
        kwargs = dict(config["init_kwargs"])
        kwargs.update(config.get("extensions") or {})
        nrr = int(config.get("neural_rendering_resolution", 64))
        with torch.device(device):
            model = PanoHeadGenerator(**kwargs, neural_rendering_resolution=nrr)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"PanoHead configuration not supported: {_short(exc)}") from None
    return model


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


def _checked_model(rec: RecoveredGenerator, config: Mapping[str, Any], source: str,
                   device: str | torch.device = "cpu") -> PanoHeadGenerator:
    model = build_generator(config, device)
    load_state_strict(model, rec.state, source=source)
    return model


def convert_checkpoint(src: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Convert an official checkpoint to ``OUT.safetensors`` + ``OUT.json``; returns the tensor file.

    ``out`` may be an existing folder (the file is then named after ``src``). The state is
    checked strictly against the rebuilt generator before anything is written. The sidecar's
    meta holds the format, the source file name/size/SHA-256, the configuration
    (:func:`generator_config`), the class names with their module-source hashes, and unknown
    class names; the sidecar itself lists every key with shape and dtype.
    """
    src = Path(src)
    out = Path(out)
    if out.is_dir():
        out = out / (src.stem + ".safetensors")
    rec = read_official_pickle(src)
    config = generator_config(rec)
    _checked_model(rec, config, src.name)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "source": {"file": src.name, "size_bytes": src.stat().st_size, "sha256": _sha256_file(src)},
        "config": config,
        "classes": rec.classes,
        "unknown_classes": rec.unknown_classes,
    }
    tensors = {k: v.contiguous().clone() for k, v in rec.state.items()}
    try:
        return save_checkpoint(out, tensors, meta)
    except OSError as exc:
        raise InputError(f"cannot write {out}: {exc.strerror or exc}") from None


def load_generator(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[PanoHeadGenerator, dict]:
    """The generator (eval mode, on ``device``) and its meta from a converted checkpoint pair.

    A ``.pkl`` is converted in memory with a warning (run ``panohair convert-panohead`` once to
    avoid repeating that). Every key and shape must match the rebuilt model (one-line
    InputError otherwise, as for any corrupt, truncated or foreign file).
    """
    path = Path(path)
    if path.suffix == ".pkl":
        warnings.warn(f"{path.name} is an official pickle: converting it in memory (safely); run "
                      "'panohair convert-panohead' once to load faster", stacklevel=2)
        rec = read_official_pickle(path)
        config = generator_config(rec)
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": config,
                "source": {"file": path.name}, "classes": rec.classes,
                "unknown_classes": rec.unknown_classes}
        model = _checked_model(rec, config, path.name)
        return model.to(device).eval(), meta
    tensors, meta = load_checkpoint(path)
    if meta.get("format") != FORMAT:
        raise InputError(f"{path}: not a converted PanoHead checkpoint (format {meta.get('format')!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise InputError(f"{path}: unsupported converted-checkpoint version {meta.get('format_version')!r}")
    config = meta.get("config")
    if not isinstance(config, Mapping) or not isinstance(config.get("init_kwargs"), Mapping):
        raise InputError(f"{path}: converted checkpoint has no generator configuration")
    model = build_generator(config)
    load_state_strict(model, tensors, source=str(path))
    return model.to(device).eval(), meta


def run(cfg) -> None:
    """``panohair convert-panohead CHECKPOINT OUT`` (config: ConvertPanoHeadConfig)."""
    from panohair.progress import track

    for _ in track([0], "converting PanoHead checkpoint"):
        st_path = convert_checkpoint(cfg.checkpoint, cfg.out)
    sidecar = json.loads(st_path.with_suffix(".json").read_text(encoding="utf-8"))
    values = sum(math.prod(t["shape"]) for t in sidecar["tensors"].values())
    print(f"wrote {st_path} and {st_path.with_suffix('.json')}: {len(sidecar['tensors'])} tensors, "
          f"{values / 1e6:.1f} M values from {sidecar['meta']['source']['file']}")
