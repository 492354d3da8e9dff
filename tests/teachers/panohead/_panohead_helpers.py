"""Test helpers: small random PanoHead generators and pickles in the official file structure.

The pickles are written the way PanoHead's training loop writes its snapshots (reference §15.1):
a dict {training_set_kwargs, G, D, G_ema, augment_pipe}; every persistent module is a call of
``torch_utils.persistence._reconstruct_persistent_obj`` with {type, version 6, module_src,
class_name, state}; kwargs are ``dnnlib.util.EasyDict``; the ray sampler is a plain
``training.volumetric_rendering.ray_sampler.RaySampler`` object; the decoder holds real
``torch.nn.Sequential``/``Softplus`` objects; tensors are pickled by torch itself
(``_rebuild_tensor_v2``/``_rebuild_parameter`` with ``_load_from_bytes`` storages); NumPy scalars
appear as attributes. The official names are provided while writing by stand-in modules put in
``sys.modules``; the stand-in ``_reconstruct_persistent_obj`` raises if anything ever calls it,
and every ``module_src`` would create a marker file if it were executed.
"""

from __future__ import annotations

import copy
import pickle
import sys
import types
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from panohair.teachers.panohead.generator import (
    RELEASE_INIT_KWARGS,
    PanoHeadGenerator,
    random_init_,
)

#: Which official source file defines each class (only used to make the module_src texts).
SOURCE_FILE = {
    "TriPlaneGenerator": "training/triplane.py",
    "OSGDecoder": "training/triplane.py",
    "SuperresolutionHybrid8XDC": "training/superresolution.py",
    "ImportanceRenderer": "training/volumetric_rendering/renderer.py",
    "MipRayMarcher2": "training/volumetric_rendering/ray_marcher.py",
}
DEFAULT_SOURCE = "training/networks_stylegan2.py"


def small_init_kwargs(triplane_size: int = 64, samples: int = 12) -> dict[str, Any]:
    """Official-style init kwargs of a reduced-channel model (fast on one CPU core)."""
    kw = copy.deepcopy(RELEASE_INIT_KWARGS)
    kw.update(channel_base=512, channel_max=32, sr_channels=[8, 4], triplane_size=triplane_size)
    kw["rendering_kwargs"].update(depth_resolution=samples, depth_resolution_importance=samples)
    return kw


def small_generator(seed: int = 0, triplane_size: int = 64, samples: int = 12,
                    resolution: int = 16) -> PanoHeadGenerator:
    """A seeded random reduced-channel generator (eval mode)."""
    kw = small_init_kwargs(triplane_size, samples)
    g = PanoHeadGenerator(**kw, neural_rendering_resolution=resolution)
    return random_init_(g, torch.Generator().manual_seed(seed))


# --------------------------------------------------------------------------------------------
# Stand-ins for the official globals (used only while writing)
# --------------------------------------------------------------------------------------------

def _never_called(meta):  # pragma: no cover - must never run
    raise RuntimeError("the stand-in _reconstruct_persistent_obj was called")


_never_called.__module__ = "torch_utils.persistence"
_never_called.__qualname__ = _never_called.__name__ = "_reconstruct_persistent_obj"


class EasyDict(dict):
    pass


EasyDict.__module__ = "dnnlib.util"
EasyDict.__qualname__ = "EasyDict"


class RaySampler:
    pass


RaySampler.__module__ = "training.volumetric_rendering.ray_sampler"
RaySampler.__qualname__ = "RaySampler"


@contextmanager
def official_names() -> Iterator[None]:
    """Make the official module paths resolvable for pickle's by-name saving, temporarily."""
    mods = {
        "torch_utils": {}, "torch_utils.persistence": {"_reconstruct_persistent_obj": _never_called},
        "dnnlib": {}, "dnnlib.util": {"EasyDict": EasyDict},
        "training": {}, "training.volumetric_rendering": {},
        "training.volumetric_rendering.ray_sampler": {"RaySampler": RaySampler},
    }
    saved = {name: sys.modules.get(name) for name in mods}
    try:
        for name, attrs in mods.items():
            m = types.ModuleType(name)
            for k, v in attrs.items():
                setattr(m, k, v)
            sys.modules[name] = m
        yield
    finally:
        for name, old in saved.items():
            if old is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = old


class _Persistent:
    """Pickles as the official persistent-object record."""

    def __init__(self, meta: dict):
        self.meta = meta

    def __reduce__(self):
        return (_never_called, (self.meta,))


class Evil:
    """Pickles as a call of any global with arguments (e.g. os.system)."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


def module_source(class_name: str, marker: Path) -> str:
    """A stand-in module_src that would create ``marker`` if anyone executed it."""
    path = SOURCE_FILE.get(class_name, DEFAULT_SOURCE)
    return (f"# {path} (stand-in)\nimport pathlib\n"
            f"pathlib.Path({str(marker)!r}).write_text('module_src was executed')\n")


def _easy(value: Any) -> Any:
    if isinstance(value, Mapping):
        return EasyDict({k: _easy(v) for k, v in value.items()})
    return value


def _module_dict(params: OrderedDict, buffers: OrderedDict, children: OrderedDict) -> dict:
    """The __dict__ fields every nn.Module has (as torch 1.x/2.x pickle them)."""
    return {
        "training": False,
        "_parameters": params,
        "_buffers": buffers,
        "_non_persistent_buffers_set": set(),
        "_backward_pre_hooks": OrderedDict(),
        "_backward_hooks": OrderedDict(),
        "_is_full_backward_hook": None,
        "_forward_hooks": OrderedDict(),
        "_forward_pre_hooks": OrderedDict(),
        "_state_dict_hooks": OrderedDict(),
        "_load_state_dict_pre_hooks": OrderedDict(),
        "_modules": children,
    }


def _scalars(mod: nn.Module) -> dict:
    """Plain attributes (ints, floats, strings, bools); float gains as NumPy scalars like the
    official np.float64 gains."""
    out = {}
    for k, v in vars(mod).items():
        if k.startswith("_") or isinstance(v, (Tensor, nn.Module)):
            continue
        if isinstance(v, float) and "gain" in k:
            out[k] = np.float64(v)
        elif isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
    return out


def _record(mod: nn.Module, prefix: str, state: Mapping[str, Tensor], marker: Path,
            root_extra: dict | None = None) -> Any:
    params = OrderedDict()
    for name, p in mod._parameters.items():
        if p is not None and prefix + name in state:
            params[name] = nn.Parameter(state[prefix + name].detach().clone(), requires_grad=False)
    buffers = OrderedDict()
    for name, b in mod._buffers.items():
        if b is not None and prefix + name in state:
            buffers[name] = state[prefix + name].detach().clone()
    children = OrderedDict((name, _record(child, f"{prefix}{name}.", state, marker))
                           for name, child in mod._modules.items())
    if isinstance(mod, nn.Sequential):
        seq = nn.Sequential()
        seq.training = False
        object.__setattr__(seq, "_modules", children)
        return seq
    if isinstance(mod, nn.Softplus):
        sp = nn.Softplus()
        sp.training = False
        return sp
    body = _module_dict(params, buffers, children)
    body.update(_scalars(mod))
    cls = mod.official_class
    if cls == "RaySampler":
        obj = RaySampler()
        obj.__dict__.update(body)
        return obj
    if cls == "ImportanceRenderer":
        body["plane_axes"] = torch.eye(3)[torch.tensor([[0, 1, 2], [0, 2, 1], [1, 2, 0]])]  # plain attribute
    body["_init_args"] = ()
    body["_init_kwargs"] = EasyDict()
    if root_extra:
        body.update(root_extra)
    meta = {"type": "class", "version": 6, "module_src": module_source(cls, marker),
            "class_name": cls, "state": body}
    return _Persistent(meta)


def official_checkpoint(g: PanoHeadGenerator, init_kwargs: Mapping[str, Any], marker: Path,
                        state: Mapping[str, Tensor] | None = None, with_training_state: bool = True,
                        extra: Mapping[str, Any] | None = None) -> dict:
    """The snapshot dict of an official training run, with G_ema from ``g``'s ``state`` (default:
    its state dict; pass a tampered copy to test errors). ``extra`` adds attributes to G_ema."""
    state = g.state_dict() if state is None else state
    root = {"_init_kwargs": _easy(init_kwargs), "rendering_kwargs": dict(g.rendering_kwargs),
            "neural_rendering_resolution": g.neural_rendering_resolution}
    root.update(extra or {})
    data = {"training_set_kwargs": {"class_name": "training.dataset.MaskLabeledDataset",
                                    "path": "/data/ffhq-f", "use_labels": True, "xflip": True},
            "G_ema": _record(g, "", state, marker, root)}
    if with_training_state:
        data["G"] = _record(g, "", state, marker, dict(root))
        d_state = _module_dict(OrderedDict(w=nn.Parameter(torch.randn(4, 4), requires_grad=False)),
                               OrderedDict(), OrderedDict())
        d_state.update(_init_args=(), _init_kwargs=EasyDict(c_dim=25))
        data["D"] = _Persistent({"type": "class", "version": 6, "class_name": "MaskDualDiscriminatorV2",
                                 "module_src": module_source("D", marker), "state": d_state})
        data["augment_pipe"] = None
    return data


def write_official_pickle(path: Path, data: dict, protocol: int = 4) -> Path:
    with official_names():
        path.write_bytes(pickle.dumps(data, protocol=protocol))
    return path
