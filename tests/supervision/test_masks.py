"""Hair segmenters: the interface, the ONNX face-parsing runner and its errors."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from panohair.errors import InputError
from panohair.supervision.masks import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    HairSegmenter,
    OnnxHairSegmenter,
    check_masks,
    load_hair_segmenter,
)

HAVE_ORT = importlib.util.find_spec("onnxruntime") is not None
HAVE_ONNX = importlib.util.find_spec("onnx") is not None and HAVE_ORT
needs_onnx = pytest.mark.skipif(not HAVE_ONNX, reason="onnx and onnxruntime are not installed "
                                "(optional test dependencies: pip install onnx onnxruntime)")

# A 1×1 convolution from normalised RGB to 4 class scores; class 2 ("hair") wins on dark pixels.
WEIGHT = np.array([[1, 1, 1], [0, 0, 0], [-2, -2, -2], [0.5, -0.5, 0]], dtype=np.float32)
BIAS = np.array([0.0, 0.1, -0.5, 0.0], dtype=np.float32)


def _model(path, labels: bool = False, fixed: int | None = None):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    dims = [fixed or "N", 3, fixed or "H", fixed or "W"]
    if fixed:
        dims[0] = 1
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, dims)
    nodes = [helper.make_node("Conv", ["images", "w", "b"], ["scores"])]
    inits = [numpy_helper.from_array(WEIGHT.reshape(4, 3, 1, 1), "w"), numpy_helper.from_array(BIAS, "b")]
    if labels:
        nodes.append(helper.make_node("ArgMax", ["scores"], ["labels"], axis=1, keepdims=0))
        out = helper.make_tensor_value_info("labels", TensorProto.INT64, None)
    else:
        out = helper.make_tensor_value_info("scores", TensorProto.FLOAT, None)
    graph = helper.make_graph(nodes, "parsing", [inp], [out], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def _expected_scores(images: torch.Tensor) -> torch.Tensor:
    mean = torch.tensor(IMAGENET_MEAN).reshape(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).reshape(1, 3, 1, 1)
    x = (images - mean) / std
    return torch.einsum("kc,nchw->nkhw", torch.from_numpy(WEIGHT), x) + torch.from_numpy(BIAS)[None, :, None, None]


def _images(n=2, size=16, seed=0):
    return torch.rand(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


def test_no_model_is_a_clear_error(tmp_path):
    for model in (None, ""):
        with pytest.raises(InputError, match="no hair segmenter given"):
            load_hair_segmenter(model)
    with pytest.raises(InputError, match="does not exist"):
        load_hair_segmenter(tmp_path / "parsing.onnx")
    with pytest.raises(InputError, match="is not a file"):
        load_hair_segmenter(tmp_path)


@pytest.mark.skipif(HAVE_ORT, reason="onnxruntime is installed")
def test_missing_onnxruntime_is_a_clear_error(tmp_path):
    p = tmp_path / "parsing.onnx"
    p.write_bytes(b"x")
    with pytest.raises(InputError, match="needs onnxruntime"):
        load_hair_segmenter(p)


def test_check_masks():
    images = torch.zeros(2, 3, 8, 8)
    assert torch.equal(check_masks(torch.full((2, 1, 8, 8), 2.0), images), torch.ones(2, 1, 8, 8))
    with pytest.raises(InputError, match="shape"):
        check_masks(torch.zeros(2, 8, 8), images)
    with pytest.raises(InputError, match="expected a tensor"):
        check_masks(np.zeros((2, 1, 8, 8)), images)


@needs_onnx
def test_soft_and_hard_hair_class_selection(tmp_path):
    path = _model(tmp_path / "parsing.onnx")
    images = _images()
    seg = load_hair_segmenter(path, hair_class=2, input_size=None)
    assert isinstance(seg, HairSegmenter)
    soft = seg(images)
    expected = torch.softmax(_expected_scores(images), 1)[:, 2:3]
    assert soft.shape == (2, 1, 16, 16) and torch.allclose(soft, expected, atol=1e-5)
    hard = OnnxHairSegmenter(path, hair_class=2, input_size=None, soft=False)(images)
    assert torch.equal(hard, (_expected_scores(images).argmax(1, keepdim=True) == 2).float())
    assert 0 < float(hard.mean()) < 1
    other = OnnxHairSegmenter(path, hair_class=0, input_size=None, soft=False)(images)
    assert not torch.equal(other, hard)  # the class is configurable


@needs_onnx
def test_label_maps_resizing_and_fixed_batch(tmp_path):
    images = _images(3, 16, 1)
    labels = OnnxHairSegmenter(_model(tmp_path / "labels.onnx", labels=True), hair_class=2, input_size=None)(images)
    assert torch.equal(labels, (_expected_scores(images).argmax(1, keepdim=True) == 2).float())
    # A model with a fixed 1 × 3 × 8 × 8 input: images are resized to 8², run one at a time, and
    # the masks come back at 16².
    seg = OnnxHairSegmenter(_model(tmp_path / "fixed.onnx", fixed=8), hair_class=2, input_size=None)
    assert seg.input_size == 8 and seg.fixed_batch == 1
    m = seg(images)
    assert m.shape == (3, 1, 16, 16) and float(m.min()) >= 0 and float(m.max()) <= 1


@needs_onnx
def test_invalid_models_and_classes(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not an onnx model")
    with pytest.raises(InputError, match="not a valid ONNX model") as exc:
        load_hair_segmenter(junk)
    assert "\n" not in str(exc.value)
    path = _model(tmp_path / "parsing.onnx")
    with pytest.raises(InputError, match="out of range for a model with 4 classes"):
        OnnxHairSegmenter(path, hair_class=17, input_size=None)(_images())
    with pytest.raises(InputError, match="output_index"):
        OnnxHairSegmenter(path, output_index=3)
    with pytest.raises(InputError, match=r"expects images \(N, 3, H, W\)"):
        OnnxHairSegmenter(path, hair_class=2)(torch.zeros(1, 1, 8, 8))
