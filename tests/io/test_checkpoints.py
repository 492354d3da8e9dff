"""Checkpoints: bit-exact round trips, atomic writes, verified loads, exact training resume."""

from __future__ import annotations

import hashlib
import json
import os
import pickle

import pytest
import torch
from torch import nn

import panohair.io.checkpoints as ckpt
from panohair.errors import InputError
from panohair.io.checkpoints import (
    checkpoint_paths,
    load_checkpoint,
    load_state_strict,
    optimizer_state_from_tensors,
    optimizer_state_to_tensors,
    rng_state_from_tensors,
    rng_state_to_tensors,
    save_checkpoint,
)


def _bits(t: torch.Tensor) -> torch.Tensor:
    """The raw bytes of a tensor (NaN payloads, -0.0 and all)."""
    return t.contiguous().reshape(-1).view(torch.uint8)


def _assert_bit_equal(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        assert a[k].shape == b[k].shape, k
        assert torch.equal(_bits(a[k]), _bits(b[k])), k


def _sample_tensors() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    special = torch.tensor([float("nan"), float("inf"), -float("inf"), -0.0, 1e-45, 3.4e38])
    base = torch.randn(4, 5, generator=g)
    return {
        "f32": torch.cat([torch.randn(10, generator=g), special]),
        "f64": torch.randn(3, 2, generator=g, dtype=torch.float64),
        "f16": torch.randn(7, generator=g).half(),
        "bf16": torch.randn(2, 3, generator=g).bfloat16(),
        "i64": torch.tensor([-(2**63), 2**63 - 1, 0]),
        "i32": torch.arange(-5, 5, dtype=torch.int32),
        "i8": torch.tensor([-128, 127], dtype=torch.int8),
        "u8": torch.arange(256, dtype=torch.uint8),
        "bool": torch.tensor([True, False, True]),
        "scalar": torch.tensor(2.5),
        "empty": torch.zeros(0, 3),
        "transposed": base.t(),  # non-contiguous
        "slice": base[1:3],  # a view into a larger storage
        "tied_a": base,
        "tied_b": base,  # the same tensor under a second key
    }


META = {
    "config": {"lr": 0.1, "tiny": 1e-300, "huge": 2**70, "name": "ψ-student ✓", "none": None},
    "flags": [True, False],
    "iteration": 12345,
    "nested": [[1, 2.5], {"a": []}],
}


def _one_line_error(excinfo, *needles: str) -> str:
    msg = str(excinfo.value)
    assert "\n" not in msg
    for n in needles:
        assert n in msg, (n, msg)
    return msg


# --------------------------------------------------------------------------------------------
# Round trip and format
# --------------------------------------------------------------------------------------------

def test_round_trip_is_bit_exact(tmp_path):
    tensors = _sample_tensors()
    out = save_checkpoint(tmp_path / "run" / "step100", tensors, META)
    assert out == tmp_path / "run" / "step100.safetensors"
    assert out.with_suffix(".json").is_file()
    loaded, meta = load_checkpoint(out)
    _assert_bit_equal({k: v.detach() for k, v in tensors.items()}, loaded)
    assert meta == META
    assert all(t.device.type == "cpu" for t in loaded.values())
    # The same pair is reachable by every name of it.
    for name in ("run/step100", "run/step100.json"):
        again, _ = load_checkpoint(tmp_path / name)
        _assert_bit_equal(loaded, again)


def test_sidecar_contents(tmp_path):
    tensors = {"w": torch.ones(2, 3), "b": torch.zeros(3, dtype=torch.float64)}
    st = save_checkpoint(tmp_path / "c.safetensors", tensors, {"k": 1})
    side = json.loads(st.with_suffix(".json").read_text())
    assert side["format"] == "panohair-checkpoint"
    assert side["format_version"] == 1
    assert side["meta"] == {"k": 1}
    assert side["sha256"] == hashlib.sha256(st.read_bytes()).hexdigest()
    assert side["size_bytes"] == st.stat().st_size
    assert side["tensors"] == {"b": {"shape": [3], "dtype": "float64"},
                               "w": {"shape": [2, 3], "dtype": "float32"}}


def test_grad_tensors_and_params_are_stored(tmp_path):
    lin = nn.Linear(3, 2)
    save_checkpoint(tmp_path / "m", dict(lin.named_parameters()), {})
    loaded, _ = load_checkpoint(tmp_path / "m")
    assert torch.equal(loaded["weight"], lin.weight.detach())
    assert not loaded["weight"].requires_grad


def test_paths():
    assert checkpoint_paths("a/b") == (ckpt.Path("a/b.safetensors"), ckpt.Path("a/b.json"))
    assert checkpoint_paths("a/b.safetensors")[1] == ckpt.Path("a/b.json")
    assert checkpoint_paths("a/b.pt")[0] == ckpt.Path("a/b.pt.safetensors")


@pytest.mark.parametrize(
    "bad",
    [{"t": (1, 2)}, {"nan": float("nan")}, {1: "int key"}, {"s": {1, 2}}, {"x": torch.tensor(1.0)},
     {"deep": [{"obj": object()}]}],
)
def test_meta_must_be_plain_json(tmp_path, bad):
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "c", {"x": torch.ones(1)}, bad)
    assert list(tmp_path.iterdir()) == []


def test_meta_must_be_a_dict(tmp_path):
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "c", {"x": torch.ones(1)}, [1, 2])


def test_tensors_must_be_tensors(tmp_path):
    with pytest.raises(TypeError):
        save_checkpoint(tmp_path / "c", {"x": [1.0]}, {})
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------------
# Atomicity
# --------------------------------------------------------------------------------------------

def _old_checkpoint(tmp_path):
    old = {"w": torch.arange(6.0).reshape(2, 3)}
    save_checkpoint(tmp_path / "c", old, {"version": "old"})
    return old


def _partial_write_then_fail(tensors, filename, metadata=None):
    with open(filename, "wb") as f:
        f.write(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"partial")
    raise OSError(28, "No space left on device")


def _fail(*args, **kwargs):
    raise OSError(5, "Input/output error")


@pytest.mark.parametrize("target, replacement", [
    ("_st_save_file", _partial_write_then_fail),  # dies while writing the tensors
    ("_sha256", _fail),                            # dies after the tensors, before the sidecar
    ("_fsync", _fail),                             # dies flushing the tensor file
])
def test_failed_save_keeps_old_checkpoint(tmp_path, monkeypatch, target, replacement):
    old = _old_checkpoint(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    monkeypatch.setattr(ckpt, target, replacement)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path / "c", {"w": torch.zeros(5)}, {"version": "new"})
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no temporary files left
    tensors, meta = load_checkpoint(tmp_path / "c")
    assert meta == {"version": "old"}
    _assert_bit_equal(old, tensors)


def test_failure_writing_sidecar_keeps_old_checkpoint(tmp_path, monkeypatch):
    old = _old_checkpoint(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    real_fsync = os.fsync
    calls = []

    def fsync_fails_second(fd):  # 1st: tensor file, 2nd: sidecar
        calls.append(fd)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real_fsync(fd)

    monkeypatch.setattr(ckpt.os, "fsync", fsync_fails_second)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path / "c", {"w": torch.zeros(5)}, {"version": "new"})
    monkeypatch.undo()
    assert len(calls) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    tensors, meta = load_checkpoint(tmp_path / "c")
    assert meta == {"version": "old"}
    _assert_bit_equal(old, tensors)


def test_failed_first_save_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(ckpt, "_st_save_file", _partial_write_then_fail)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path / "c", {"w": torch.zeros(5)}, {})
    assert list(tmp_path.iterdir()) == []


def test_crash_between_renames_is_reported_not_silent(tmp_path, monkeypatch):
    """Tensor file renamed, sidecar not yet: the pair is reported incomplete, never mixed."""
    _old_checkpoint(tmp_path)
    real_replace = os.replace
    calls = []

    def replace_fails_second(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(5, "simulated crash")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace_fails_second)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path / "c", {"w": torch.zeros(5)}, {"version": "new"})
    monkeypatch.undo()
    assert str(calls[0]).endswith(".safetensors") and str(calls[1]).endswith(".json")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.safetensors"]
    with pytest.raises(InputError) as ei:
        load_checkpoint(tmp_path / "c")
    _one_line_error(ei, "c.safetensors", "missing")


def test_overwrite_replaces_pair(tmp_path):
    _old_checkpoint(tmp_path)
    save_checkpoint(tmp_path / "c", {"w": torch.zeros(5)}, {"version": "new"})
    tensors, meta = load_checkpoint(tmp_path / "c")
    assert meta == {"version": "new"} and torch.equal(tensors["w"], torch.zeros(5))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "c.safetensors"]


# --------------------------------------------------------------------------------------------
# Corruption: each case is one line naming the file
# --------------------------------------------------------------------------------------------

@pytest.fixture
def saved(tmp_path):
    st = save_checkpoint(tmp_path / "c", {"a": torch.randn(64, 8), "b": torch.arange(10)},
                         {"m": 1})
    return st, st.with_suffix(".json")


@pytest.mark.parametrize("path", ["", ".", "/"])
def test_a_path_without_a_file_name_is_a_one_line_error(path):
    with pytest.raises(InputError) as ei:
        load_checkpoint(path)
    _one_line_error(ei, "names no file")


def test_missing_file(tmp_path):
    with pytest.raises(InputError) as ei:
        load_checkpoint(tmp_path / "absent")
    _one_line_error(ei, "absent.safetensors", "not found")


@pytest.mark.parametrize("keep", [4, 8, 100, -1])
def test_truncated_file(saved, keep):
    st, _ = saved
    data = st.read_bytes()
    st.write_bytes(data[:keep] if keep >= 0 else data[:-7])
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    msg = _one_line_error(ei, str(st))
    assert "truncated" in msg


def test_flipped_bytes_hash_mismatch(saved):
    st, _ = saved
    data = bytearray(st.read_bytes())
    data[-10] ^= 0xFF  # inside the tensor data: framing intact, content wrong
    st.write_bytes(bytes(data))
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(st), "SHA-256 mismatch")


def test_trailing_garbage(saved):
    st, _ = saved
    st.write_bytes(st.read_bytes() + b"junk")
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(st), "corrupt")


def test_not_a_safetensors_file(tmp_path, monkeypatch):
    st = tmp_path / "pickled.safetensors"
    torch.save({"a": torch.ones(3)}, st)  # a zip/pickle file under the wrong name
    st.with_suffix(".json").write_text("{}")

    def no_unpickling(*a, **k):
        raise AssertionError("load_checkpoint must never unpickle")

    monkeypatch.setattr(torch, "load", no_unpickling)
    monkeypatch.setattr(pickle, "load", no_unpickling)
    monkeypatch.setattr(pickle, "loads", no_unpickling)
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(st), "not a safetensors file")
    (tmp_path / "text.safetensors").write_text("hello, I am a text file of some length")
    with pytest.raises(InputError) as ei:
        load_checkpoint(tmp_path / "text.safetensors")
    _one_line_error(ei, "text.safetensors", "not a safetensors file")


def test_missing_json(saved):
    st, js = saved
    js.unlink()
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(st), "c.json", "missing")


def test_malformed_json(saved):
    st, js = saved
    js.write_text('{"format": "panohair-checkpoint", ')
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(js), "not valid JSON")


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d.update(format="something-else"), "wrong format"),
    (lambda d: d.pop("format"), "wrong format"),
    (lambda d: d.update(format_version=2), "format_version"),
    (lambda d: d.update(sha256=None), "sha256"),
    (lambda d: d.pop("meta"), "meta"),
])
def test_json_with_wrong_format(saved, edit, needle):
    st, js = saved
    side = json.loads(js.read_text())
    edit(side)
    js.write_text(json.dumps(side))
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(js), needle)


def test_json_not_an_object(saved):
    st, js = saved
    js.write_text("[1, 2]")
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(js))


@pytest.mark.parametrize("edit, needles", [
    (lambda t: t.pop("b"), ["present but not listed", "b"]),
    (lambda t: t.update(extra={"shape": [1], "dtype": "float32"}), ["listed but absent", "extra"]),
    (lambda t: t["a"].update(shape=[8, 64]), ["differ", "a"]),
    (lambda t: t["a"].update(dtype="float16"), ["differ", "float16"]),
])
def test_key_list_mismatch(saved, edit, needles):
    st, js = saved
    side = json.loads(js.read_text())
    edit(side["tensors"])
    js.write_text(json.dumps(side))
    with pytest.raises(InputError) as ei:
        load_checkpoint(st)
    _one_line_error(ei, str(st), "tensor list does not match", *needles)


def test_wrong_sidecar_for_file(tmp_path):
    """A sidecar from another checkpoint beside this tensor file: hash mismatch."""
    a = save_checkpoint(tmp_path / "a", {"x": torch.ones(3)}, {})
    b = save_checkpoint(tmp_path / "b", {"x": torch.zeros(3)}, {})
    os.replace(b.with_suffix(".json"), a.with_suffix(".json"))
    with pytest.raises(InputError) as ei:
        load_checkpoint(a)
    _one_line_error(ei, "SHA-256 mismatch")


def test_bad_device(saved):
    with pytest.raises(InputError) as ei:
        load_checkpoint(saved[0], device="warp-drive")
    _one_line_error(ei, "warp-drive")


# --------------------------------------------------------------------------------------------
# Strict module loading
# --------------------------------------------------------------------------------------------

class _Net(nn.Module):
    def __init__(self):
        super().__init__()
        self.fc1 = nn.Linear(3, 4)
        self.fc2 = nn.Linear(4, 2)
        self.register_buffer("scale", torch.tensor([2.0]))

    def forward(self, x):
        return self.fc2(torch.tanh(self.fc1(x))) * self.scale


def test_load_state_strict_round_trip(tmp_path):
    torch.manual_seed(0)
    a, b = _Net(), _Net()
    tensors = {f"model.{k}": v for k, v in a.state_dict().items()}
    tensors["optimizer.other"] = torch.ones(1)  # other prefixes are ignored
    save_checkpoint(tmp_path / "c", tensors, {})
    loaded, _ = load_checkpoint(tmp_path / "c")
    load_state_strict(b, loaded, prefix="model.")
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k])


@pytest.mark.parametrize("edit, needles", [
    (lambda t: t.pop("fc1.bias"), ["1 missing", "fc1.bias"]),
    (lambda t: t.update({"fc3.weight": torch.ones(1)}), ["1 unexpected", "fc3.weight"]),
    (lambda t: t.update({"fc1.weight": torch.ones(3, 4)}), ["mismatched", "fc1.weight", "(3, 4)"]),
    (lambda t: t.update({"scale": torch.ones(1, dtype=torch.float64)}), ["mismatched", "float64"]),
])
def test_load_state_strict_errors(edit, needles):
    net = _Net()
    tensors = {k: v.clone() for k, v in net.state_dict().items()}
    edit(tensors)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(InputError) as ei:
        load_state_strict(net, tensors, source="ckpt.safetensors")
    _one_line_error(ei, "_Net", "ckpt.safetensors", *needles)
    for k, v in before.items():  # nothing was loaded
        assert torch.equal(v, net.state_dict()[k])


def test_load_state_strict_lists_only_first_keys():
    net = nn.Sequential(*[nn.Linear(2, 2) for _ in range(10)])
    with pytest.raises(InputError) as ei:
        load_state_strict(net, {})
    msg = _one_line_error(ei, "20 missing", "...")
    assert msg.count(".weight") + msg.count(".bias") == 5


# --------------------------------------------------------------------------------------------
# Exact resume: optimizer + RNG
# --------------------------------------------------------------------------------------------

def _train_steps(model, opt, gen, n):
    for _ in range(n):
        x = torch.randn(16, 3, generator=gen)
        h = torch.nn.functional.dropout(model.fc1(x), p=0.3, training=True)  # global RNG
        loss = (model.fc2(torch.tanh(h)) * model.scale - 0.5).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


OPTIMIZERS = [
    (torch.optim.Adam, {"lr": 1e-2}),
    (torch.optim.Adam, {"lr": 1e-2, "amsgrad": True, "weight_decay": 1e-3, "betas": (0.8, 0.9)}),
    (torch.optim.AdamW, {"lr": 1e-2}),
    (torch.optim.SGD, {"lr": 1e-2, "momentum": 0.9, "nesterov": True}),
]


@pytest.mark.parametrize("cls, kwargs", OPTIMIZERS)
def test_resume_is_exact(tmp_path, cls, kwargs):
    torch.manual_seed(0)
    model = _Net()
    opt = cls(model.parameters(), **kwargs)
    gen = torch.Generator().manual_seed(1)
    _train_steps(model, opt, gen, 3)

    opt_tensors, opt_meta = optimizer_state_to_tensors(opt)
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update(opt_tensors)
    tensors.update(rng_state_to_tensors({"data": gen}))
    save_checkpoint(tmp_path / "resume", tensors, {"optimizer": opt_meta, "iteration": 3})

    _train_steps(model, opt, gen, 4)  # the uninterrupted run
    reference = {k: v.clone() for k, v in model.state_dict().items()}
    ref_state = opt.state_dict()["state"]

    # A fresh process: other initial weights, fresh optimizer and generator, other global RNG.
    torch.manual_seed(123)
    model2 = _Net()
    opt2 = cls(model2.parameters(), **kwargs)
    gen2 = torch.Generator().manual_seed(99)
    loaded, meta = load_checkpoint(tmp_path / "resume")
    load_state_strict(model2, loaded, prefix="model.")
    optimizer_state_from_tensors(opt2, loaded, meta["optimizer"])
    rng_state_from_tensors(loaded, {"data": gen2})
    for g_ref, g_new in zip(opt.param_groups, opt2.param_groups):  # hyper-parameters, types too
        hyper = [k for k in g_ref if k != "params"]
        assert [(g_new[k], type(g_new[k])) for k in hyper] == [(g_ref[k], type(g_ref[k]))
                                                               for k in hyper]
    _train_steps(model2, opt2, gen2, 4)

    for k, v in reference.items():
        assert torch.equal(v, model2.state_dict()[k]), k
    state2 = opt2.state_dict()["state"]
    assert state2.keys() == ref_state.keys()
    for idx in ref_state:
        for name, v in ref_state[idx].items():
            w = state2[idx][name]
            if isinstance(v, torch.Tensor):
                assert v.dtype == w.dtype and torch.equal(v, w), (idx, name)
            else:
                assert v == w


def test_adam_state_layout_and_types():
    p = nn.Parameter(torch.randn(3))
    opt = torch.optim.Adam([p], lr=1e-3, betas=(0.5, 0.6))
    p.grad = torch.ones(3)
    opt.step()
    tensors, meta = optimizer_state_to_tensors(opt)
    assert set(tensors) == {"optimizer.state.0.step", "optimizer.state.0.exp_avg",
                            "optimizer.state.0.exp_avg_sq"}
    assert tensors["optimizer.state.0.step"].dtype == torch.float32
    json.dumps(meta, allow_nan=False)  # plain JSON
    assert meta["class"] == "Adam"
    # Tuples come back as tuples, after a trip through JSON.
    p2 = nn.Parameter(torch.randn(3))
    opt2 = torch.optim.Adam([p2], lr=1.0)
    optimizer_state_from_tensors(opt2, tensors, json.loads(json.dumps(meta)))
    assert opt2.param_groups[0]["betas"] == (0.5, 0.6)
    assert opt2.param_groups[0]["lr"] == 1e-3
    # Restored state is a copy: stepping does not alter the checkpoint tensors.
    snapshot = {k: v.clone() for k, v in tensors.items()}
    p2.grad = torch.ones(3)
    opt2.step()
    _assert_bit_equal(snapshot, tensors)


def test_optimizer_mismatches_are_input_errors():
    p = nn.Parameter(torch.randn(3))
    opt = torch.optim.Adam([p])
    p.grad = torch.ones(3)
    opt.step()
    tensors, meta = optimizer_state_to_tensors(opt)
    with pytest.raises(InputError) as ei:
        optimizer_state_from_tensors(torch.optim.SGD([nn.Parameter(torch.ones(3))], lr=1), tensors,
                                     meta)
    _one_line_error(ei, "Adam", "SGD")
    with pytest.raises(InputError) as ei:
        two = [nn.Parameter(torch.ones(3)), nn.Parameter(torch.ones(3))]
        optimizer_state_from_tensors(torch.optim.Adam(two), tensors, meta)
    _one_line_error(ei, "group 0")
    with pytest.raises(InputError) as ei:
        optimizer_state_from_tensors(torch.optim.Adam([nn.Parameter(torch.ones(4))]), tensors,
                                     meta)
    _one_line_error(ei, "shape")
    partial = {k: v for k, v in tensors.items() if not k.endswith("exp_avg_sq")}
    with pytest.raises(InputError) as ei:
        optimizer_state_from_tensors(torch.optim.Adam([nn.Parameter(torch.ones(3))]), partial,
                                     meta)
    _one_line_error(ei, "exp_avg_sq", "missing")


def test_rng_restore_reproduces_numbers():
    g = torch.Generator().manual_seed(7)
    torch.randn(5, generator=g)
    torch.manual_seed(3)
    torch.rand(2)
    saved = rng_state_to_tensors({"g": g})
    assert saved["rng.gen.g"].dtype == torch.uint8 and "rng.torch" in saved
    expected_g = torch.randn(100, generator=g)
    expected_global = torch.rand(100)
    g2 = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    rng_state_from_tensors(saved, {"g": g2})
    assert torch.equal(torch.randn(100, generator=g2), expected_g)
    assert torch.equal(torch.rand(100), expected_global)


def test_rng_through_checkpoint_and_errors(tmp_path):
    g = torch.Generator().manual_seed(11)
    save_checkpoint(tmp_path / "r", rng_state_to_tensors({"a": g}, include_global=False), {})
    loaded, _ = load_checkpoint(tmp_path / "r")
    assert set(loaded) == {"rng.gen.a"}
    expected = torch.rand(10, generator=g)
    g2 = torch.Generator()
    rng_state_from_tensors(loaded, {"a": g2})
    assert torch.equal(torch.rand(10, generator=g2), expected)
    with pytest.raises(InputError) as ei:
        rng_state_from_tensors(loaded, {"b": g2})
    _one_line_error(ei, "'b'")
    with pytest.raises(InputError) as ei:
        rng_state_from_tensors({"rng.gen.a": torch.zeros(3, dtype=torch.uint8)}, {"a": g2})
    _one_line_error(ei, "'a'")
    with pytest.raises(InputError):
        rng_state_from_tensors({"rng.gen.a": torch.zeros(3)}, {"a": g2})
