"""Hair masks for teachers without labels: a segmenter interface and an ONNX face-parsing runner.

A :class:`HairSegmenter` maps RGB images (N, 3, H, W) in [0, 1] to hair masks (N, 1, H, W) in
[0, 1]. The PanoHead teacher takes any such callable; :class:`OnnxHairSegmenter` runs a
face-parsing network that the user supplies as an ONNX file (no weights ship with panohair and
none are downloaded) through onnxruntime.

The ONNX model must take one float32 NCHW image batch and return, as its output
``output_index``, either class scores (N, K, h, w) — the hair mask is then the softmax
probability of class ``hair_class`` (or, with ``soft=False``, argmax == hair_class) — or a label
map (N, h, w) / (N, 1, h, w) of integers. Images are resized to ``input_size``² (None: the
model's fixed input size, else the image size) and normalised as (x − mean)/std per channel;
masks are resized back to H × W. The defaults fit the common BiSeNet face-parsing models trained
on CelebAMask-HQ (19 classes, hair = 17, 512², ImageNet mean/std).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from panohair.errors import InputError

__all__ = [
    "BISENET_HAIR_CLASS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "HairSegmenter",
    "OnnxHairSegmenter",
    "check_masks",
    "load_hair_segmenter",
]

#: Hair label of the CelebAMask-HQ face-parsing convention (BiSeNet's 19 classes).
BISENET_HAIR_CLASS = 17
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@runtime_checkable
class HairSegmenter(Protocol):
    """images (N, 3, H, W) float in [0, 1] → hair masks (N, 1, H, W) float in [0, 1]."""

    def __call__(self, images: Tensor) -> Tensor: ...


def check_masks(masks: Any, images: Tensor, who: str = "hair segmenter") -> Tensor:
    """Validate a segmenter's output against its input; returns float masks on the images' device."""
    if not isinstance(masks, Tensor):
        raise InputError(f"{who} returned {type(masks).__name__}, expected a tensor")
    n, _, h, w = images.shape
    if tuple(masks.shape) != (n, 1, h, w):
        raise InputError(f"{who} returned masks of shape {tuple(masks.shape)}, expected {(n, 1, h, w)}")
    return masks.to(device=images.device, dtype=images.dtype).clamp(0, 1)


def _import_onnxruntime():
    try:
        import onnxruntime
    except ImportError:
        raise InputError("the ONNX hair segmenter needs onnxruntime (pip install onnxruntime)") from None
    return onnxruntime


class OnnxHairSegmenter:
    """A face-parsing ONNX model as a :class:`HairSegmenter` (see the module docstring).

    model: path of the .onnx file; hair_class: the hair label; input_size: side of the square
    network input (None: the model's fixed size, else each image's own size); mean, std:
    per-channel normalisation of [0, 1] images; output_index: which model output holds the
    scores/labels; soft: probabilities (True) or a hard 0/1 mask; providers: onnxruntime
    execution providers (default: CPU). Raises a one-line InputError when the file is missing or
    is not a loadable ONNX model, or onnxruntime is not installed.
    """

    def __init__(self, model: str | os.PathLike, hair_class: int = BISENET_HAIR_CLASS,
                 input_size: int | None = 512, mean: Sequence[float] = IMAGENET_MEAN,
                 std: Sequence[float] = IMAGENET_STD, output_index: int = 0, soft: bool = True,
                 providers: Sequence[str] | None = None):
        path = Path(model)
        if not path.exists():
            raise InputError(f"face-parsing model {path} does not exist")
        if not path.is_file():
            raise InputError(f"face-parsing model {path} is not a file")
        if hair_class < 0:
            raise InputError(f"hair class must be ≥ 0, got {hair_class}")
        if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
            raise InputError("mean and std need three values each (std > 0)")
        ort = _import_onnxruntime()
        try:
            self.session = ort.InferenceSession(str(path), providers=list(providers or ["CPUExecutionProvider"]))
        except Exception as exc:  # noqa: BLE001 (onnxruntime raises its own types: InvalidProtobuf, Fail, ...)
            reason = " ".join(str(exc).split())[:160]
            raise InputError(f"face-parsing model {path} is not a valid ONNX model ({reason})") from None
        inputs = self.session.get_inputs()
        if len(inputs) != 1:
            raise InputError(f"face-parsing model {path} must take one input, it takes {len(inputs)}")
        self.input_name = inputs[0].name
        shape = list(inputs[0].shape)
        if len(shape) != 4:
            raise InputError(f"face-parsing model {path} must take an NCHW image, its input is {shape}")
        self.fixed_batch = shape[0] if isinstance(shape[0], int) and shape[0] > 0 else None
        fixed_size = shape[2] if isinstance(shape[2], int) and shape[2] == shape[3] else None
        self.input_size = input_size if input_size is not None else fixed_size
        n_out = len(self.session.get_outputs())
        if not 0 <= output_index < n_out:
            raise InputError(f"face-parsing model {path} has {n_out} output(s); output_index {output_index} is invalid")
        self.output_name = self.session.get_outputs()[output_index].name
        self.path = path
        self.hair_class = int(hair_class)
        self.mean = torch.tensor(mean, dtype=torch.float32).reshape(1, 3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).reshape(1, 3, 1, 1)
        self.soft = bool(soft)

    def _run(self, x: np.ndarray) -> np.ndarray:
        try:
            return self.session.run([self.output_name], {self.input_name: x})[0]
        except Exception as exc:  # noqa: BLE001 (any failure of the user's model is bad input)
            reason = " ".join(str(exc).split())[:160]
            raise InputError(f"face-parsing model {self.path.name} failed on a {x.shape} input ({reason})") from None

    def _hair(self, out: np.ndarray) -> Tensor:
        """Model output → hair mask (N, 1, h, w) float32."""
        t = torch.from_numpy(np.asarray(out))
        if t.ndim == 4 and t.shape[1] == 1 and not t.dtype.is_floating_point:
            t = t[:, 0]
        if t.ndim == 3:  # label map
            return (t.long() == self.hair_class).float()[:, None]
        if t.ndim != 4 or not t.dtype.is_floating_point:
            raise InputError(f"face-parsing model {self.path.name} output has shape {tuple(t.shape)}; "
                             "expected class scores (N, K, h, w) or labels (N, h, w)")
        k = t.shape[1]
        if self.hair_class >= k:
            raise InputError(f"hair class {self.hair_class} is out of range for a model with {k} classes")
        t = t.float()
        if self.soft:
            return torch.softmax(t, dim=1)[:, self.hair_class: self.hair_class + 1]
        return (t.argmax(dim=1, keepdim=True) == self.hair_class).float()

    @torch.no_grad()
    def __call__(self, images: Tensor) -> Tensor:
        """images (N, 3, H, W) in [0, 1] → hair masks (N, 1, H, W) on the images' device."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise InputError(f"hair segmenter expects images (N, 3, H, W), got {tuple(images.shape)}")
        n, _, h, w = images.shape
        x = images.detach().to("cpu", torch.float32).clamp(0, 1)
        if self.input_size is not None and (h, w) != (self.input_size, self.input_size):
            x = F.interpolate(x, size=(self.input_size, self.input_size), mode="bilinear",
                              align_corners=False, antialias=True)
        x = ((x - self.mean) / self.std).contiguous()
        step = self.fixed_batch or n
        masks = torch.cat([self._hair(self._run(x[i: i + step].numpy())) for i in range(0, n, step)])
        if masks.shape[0] != n:
            raise InputError(f"face-parsing model {self.path.name} returned {masks.shape[0]} masks for {n} images")
        if masks.shape[-2:] != (h, w):
            if self.soft:
                masks = F.interpolate(masks, size=(h, w), mode="bilinear", align_corners=False)
            else:
                masks = F.interpolate(masks, size=(h, w), mode="nearest")
        return masks.clamp(0, 1).to(images.device, images.dtype)


def load_hair_segmenter(model: str | os.PathLike | None, **options: Any) -> HairSegmenter:
    """The ONNX segmenter for ``model`` (options as :class:`OnnxHairSegmenter`); a clear
    InputError when no model is given, the file is missing or invalid, or onnxruntime is absent."""
    if model is None or str(model) == "":
        raise InputError("no hair segmenter given: the PanoHead teacher needs a face-parsing ONNX "
                         "model (e.g. a BiSeNet exported to ONNX) to produce hair masks")
    return OnnxHairSegmenter(model, **options)
