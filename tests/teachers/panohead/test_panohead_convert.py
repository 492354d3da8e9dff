"""Official-structure pickles → safetensors + JSON → generator: bit-exact, and safe.

Random-weight generators of our implementation are written as pickles with the official file
structure (see _panohead_helpers), converted and reloaded. Nothing from a file may run: every
``module_src`` would create a marker file, and hostile reducers must be refused before they are
called.
"""

from __future__ import annotations

import builtins
import importlib
import json
import os
import pickle
from collections import OrderedDict

import pytest
import torch
from _panohead_helpers import (
    Evil,
    official_checkpoint,
    small_generator,
    small_init_kwargs,
    write_official_pickle,
)

from panohair.cli import main
from panohair.errors import InputError
from panohair.geometry.cameras import camera_vector, frontal_camera, yaw_pitch_pose
from panohair.io.safe_pickle import RefusedGlobal
from panohair.teachers.panohead.convert import (
    FORMAT,
    convert_checkpoint,
    load_generator,
    official_allow_list,
    read_official_pickle,
)
from panohair.teachers.panohead.generator import RELEASE_INIT_KWARGS, PanoHeadGenerator


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def small():
    return small_generator(3)


@pytest.fixture(scope="module")
def written(small, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ckpt")
    marker = tmp / "EXECUTED"
    pkl = write_official_pickle(tmp / "network-snapshot.pkl",
                                official_checkpoint(small, small_init_kwargs(), marker))
    return tmp, pkl, marker


def _one_line_error(exc_info) -> str:
    msg = str(exc_info.value)
    assert "\n" not in msg and msg
    return msg


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------

def test_round_trip_is_bit_exact(small, written):
    tmp, pkl, marker = written
    st_path = convert_checkpoint(pkl, tmp / "panohead")
    assert st_path == tmp / "panohead.safetensors" and (tmp / "panohead.json").is_file()
    loaded, meta = load_generator(st_path)
    assert meta["format"] == FORMAT
    assert not marker.exists(), "module source was executed"
    assert not loaded.training
    ref_sd, got_sd = small.state_dict(), loaded.state_dict()
    assert list(ref_sd) == list(got_sd)
    assert all(torch.equal(ref_sd[k], got_sd[k]) for k in ref_sd)

    z = torch.randn(2, 512, generator=_gen(1))
    c = camera_vector(yaw_pitch_pose(torch.tensor([0.3, -2.5]), torch.tensor([-0.2, 0.1])))
    pts = torch.rand(2, 500, 3, generator=_gen(2)) * 1.4 - 0.7
    outs = []
    with torch.no_grad():
        for g in (small, loaded):
            ws = g.mapping(z, frontal_camera(2), 0.7, 14)
            tg = g.trigrid(ws, "const")
            q = g.query(tg, pts)
            img = g.synthesis(ws, c, noise_mode="const", generator=_gen(3))
            outs.append({"ws": ws, "trigrid": tg, "sigma": q["sigma"], "features": q["rgb"],
                         "image_raw": img["image_raw"], "image": img["image"],
                         "depth": img["image_depth"], "delta_c": g.delta_c(z, c)})
    for k in outs[0]:
        assert torch.equal(outs[0][k], outs[1][k]), k

    side = json.loads((tmp / "panohead.json").read_text())
    m = side["meta"]
    assert m["format"] == FORMAT and m["source"]["file"] == pkl.name
    assert len(m["source"]["sha256"]) == 64 and m["source"]["size_bytes"] == pkl.stat().st_size
    assert m["config"]["neural_rendering_resolution"] == small.neural_rendering_resolution
    assert m["config"]["init_kwargs"]["rendering_kwargs"]["density_noise"] == 0.0
    assert m["config"]["extensions"]["camera_offset"] is True
    assert all(len(h) == 64 for hashes in m["classes"].values() for h in hashes)
    assert {"TriPlaneGenerator", "SynthesisLayer", "RaySampler", "Sequential"} <= set(m["classes"])
    assert m["unknown_classes"] == []
    assert set(side["tensors"]) == set(ref_sd)


def test_full_size_round_trip_recovers_all_295_tensors(tmp_path):
    g = PanoHeadGenerator(**RELEASE_INIT_KWARGS)
    marker = tmp_path / "EXECUTED"
    pkl = write_official_pickle(tmp_path / "easy-khair.pkl",
                                official_checkpoint(g, RELEASE_INIT_KWARGS, marker, with_training_state=False))
    rec = read_official_pickle(pkl)
    assert len(rec.state) == 295 and rec.neural_rendering_resolution == 64
    assert rec.init_kwargs["mapping_kwargs"] == {"num_layers": 2}
    st_path = convert_checkpoint(pkl, tmp_path)  # an existing folder: named after the pickle
    assert st_path.name == "easy-khair.safetensors"
    loaded, _ = load_generator(st_path)
    ref, got = g.state_dict(), loaded.state_dict()
    assert all(torch.equal(ref[k], got[k]) for k in ref) and len(got) == 295
    assert not marker.exists()


def test_a_pickle_loads_directly_with_a_warning(small, written):
    _, pkl, marker = written
    with pytest.warns(UserWarning, match="convert-panohead"):
        g, meta = load_generator(pkl)
    assert all(torch.equal(a, b) for a, b in zip(small.state_dict().values(), g.state_dict().values()))
    assert meta["format"] == FORMAT and not marker.exists()


def test_live_rendering_kwargs_win_and_density_noise_is_forced_off(small, tmp_path):
    kw = small_init_kwargs()
    kw["rendering_kwargs"]["depth_resolution"] = 99  # stale copy in the init kwargs
    live = dict(small.rendering_kwargs, density_noise=0.5)
    pkl = write_official_pickle(tmp_path / "n.pkl", official_checkpoint(
        small, kw, tmp_path / "M", extra={"rendering_kwargs": live, "neural_rendering_resolution": 32}))
    rec = read_official_pickle(pkl)
    assert rec.rendering_kwargs["depth_resolution"] == small.rendering_kwargs["depth_resolution"]
    assert rec.rendering_kwargs["density_noise"] == 0.0 and rec.neural_rendering_resolution == 32


def test_protocol_2_files_load_too(small, tmp_path):
    pkl = write_official_pickle(tmp_path / "p2.pkl", official_checkpoint(
        small, small_init_kwargs(), tmp_path / "M", with_training_state=False), protocol=2)
    assert len(read_official_pickle(pkl).state) == len(small.state_dict())


# --------------------------------------------------------------------------------------------
# Refusals: nothing from the file runs
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [
    lambda m: Evil(os.system, f"touch {m}"),
    lambda m: Evil(builtins.exec, f"open({str(m)!r}, 'w').close()"),
    lambda m: Evil(importlib.import_module, "os"),
    lambda m: Evil(torch.load, str(m)),
])
def test_hostile_reducers_are_refused_and_nothing_runs(small, tmp_path, make):
    marker = tmp_path / "PWNED"
    data = official_checkpoint(small, small_init_kwargs(), tmp_path / "M", with_training_state=False,
                               extra={"payload": make(marker)})
    pkl = write_official_pickle(tmp_path / "evil.pkl", data)
    with pytest.raises(RefusedGlobal) as exc:
        read_official_pickle(pkl)
    msg = _one_line_error(exc)
    assert msg.startswith("refusing to load ") and "evil.pkl" in msg
    assert not marker.exists()
    with pytest.raises(InputError):
        convert_checkpoint(pkl, tmp_path / "out")
    assert not (tmp_path / "out.safetensors").exists() and not marker.exists()


def test_os_system_is_named_in_the_refusal(small, tmp_path):
    marker = tmp_path / "PWNED"
    pkl = write_official_pickle(tmp_path / "evil.pkl", {"G_ema": Evil(os.system, f"touch {marker}")})
    with pytest.raises(RefusedGlobal, match=r"refusing to load posix\.system from evil\.pkl"):
        read_official_pickle(pkl)
    assert not marker.exists()


def test_hostile_embedded_storage_is_refused(tmp_path):
    marker = tmp_path / "PWNED"
    payload = pickle.dumps(Evil(os.system, f"touch {marker}"))
    data = {"G_ema": Evil(torch.storage._load_from_bytes, payload)}
    pkl = tmp_path / "storage.pkl"
    pkl.write_bytes(pickle.dumps(data, protocol=4))
    with pytest.raises(InputError, match="embedded tensor storage refused") as exc:
        read_official_pickle(pkl)
    _one_line_error(exc)
    assert not marker.exists()


def test_tensor_views_outside_their_storage_are_refused(tmp_path):
    storage = torch.zeros(4).untyped_storage()
    typed = torch.storage.TypedStorage(wrap_storage=storage, dtype=torch.float32, _internal=True)
    data = {"G_ema": Evil(torch._utils._rebuild_tensor_v2, typed, 0, (1000,), (1,), False, OrderedDict())}
    pkl = tmp_path / "oob.pkl"
    pkl.write_bytes(pickle.dumps(data, protocol=4))
    with pytest.raises(InputError, match="exceeds its storage") as exc:
        read_official_pickle(pkl)
    _one_line_error(exc)


def test_allow_list_is_exact():
    allowed = official_allow_list()
    for key in [("torch", "load"), ("torch.serialization", "load"), ("builtins", "eval"),
                ("builtins", "getattr"), ("numpy", "load"), ("os", "system"), ("posix", "system"),
                ("torch._utils", "_rebuild_device_tensor_from_numpy"), ("subprocess", "Popen"),
                ("torch.nn.modules.linear", "Linear"), ("collections", "namedtuple")]:
        assert key not in allowed, key
    holder = allowed[("training.networks_stylegan2", "SynthesisLayer")]
    assert holder.__module__ == "panohair.io.safe_pickle"  # an inert stand-in, nothing imported


# --------------------------------------------------------------------------------------------
# Bad files: one-line errors
# --------------------------------------------------------------------------------------------

def test_truncated_and_corrupt_pickles(written, tmp_path):
    _, pkl, _ = written
    raw = pkl.read_bytes()
    for name, data in [("half.pkl", raw[: len(raw) // 2]), ("tail.pkl", raw[:-3]),
                       ("garbage.pkl", b"\x80\x04not a pickle at all" * 10), ("empty.pkl", b"")]:
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(InputError) as exc:
            read_official_pickle(p)
        assert name in _one_line_error(exc)
    with pytest.raises(InputError, match="does not exist"):
        read_official_pickle(tmp_path / "missing.pkl")


def test_files_that_are_not_panohead_checkpoints(tmp_path):
    for data, fragment in [([1, 2, 3], "not a dict"), ({"G": 1}, "no G_ema"),
                           ({"G_ema": {"a": 1}}, "expected a persistent TriPlaneGenerator")]:
        p = tmp_path / "other.pkl"
        p.write_bytes(pickle.dumps(data, protocol=4))
        with pytest.raises(InputError, match=fragment) as exc:
            read_official_pickle(p)
        _one_line_error(exc)


def test_missing_keys_and_shape_mismatches(small, tmp_path):
    sd = dict(small.state_dict())
    missing = dict(sd)
    del missing["decoder.net.0.weight"]
    pkl = write_official_pickle(tmp_path / "missing.pkl", official_checkpoint(
        small, small_init_kwargs(), tmp_path / "M", state=missing, with_training_state=False))
    with pytest.raises(InputError, match=r"1 missing \(decoder\.net\.0\.weight\)") as exc:
        convert_checkpoint(pkl, tmp_path / "a")
    _one_line_error(exc)
    assert not (tmp_path / "a.safetensors").exists()

    bad = dict(sd)
    bad["torgb.weight"] = torch.zeros(3, 16, 1, 1)
    pkl = write_official_pickle(tmp_path / "shape.pkl", official_checkpoint(
        small, small_init_kwargs(), tmp_path / "M", state=bad, with_training_state=False))
    with pytest.raises(InputError, match=r"mismatched \(torgb\.weight: checkpoint \(3, 16, 1, 1\)") as exc:
        convert_checkpoint(pkl, tmp_path / "b")
    _one_line_error(exc)


def test_unsupported_configuration_is_one_line(small, tmp_path):
    kw = small_init_kwargs()
    kw["rendering_kwargs"]["superresolution_module"] = "training.superresolution.SuperresolutionHybrid2X"
    pkl = write_official_pickle(tmp_path / "sr.pkl", official_checkpoint(
        small, kw, tmp_path / "M", with_training_state=False,
        extra={"rendering_kwargs": kw["rendering_kwargs"]}))
    with pytest.raises(InputError, match="configuration not supported") as exc:
        convert_checkpoint(pkl, tmp_path / "c")
    _one_line_error(exc)


def test_damaged_converted_files(written, tmp_path):
    _, pkl, _ = written
    st = convert_checkpoint(pkl, tmp_path / "ok")
    data = st.read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(data[: len(data) - 100])
    (tmp_path / "cut.json").write_bytes((tmp_path / "ok.json").read_bytes())
    with pytest.raises(InputError, match="truncated") as exc:
        load_generator(tmp_path / "cut.safetensors")
    _one_line_error(exc)
    side = json.loads((tmp_path / "ok.json").read_text())
    side["meta"]["format"] = "panohair-student"
    (tmp_path / "ok.json").write_text(json.dumps(side))
    with pytest.raises(InputError, match="not a converted PanoHead checkpoint") as exc:
        load_generator(st)
    _one_line_error(exc)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------

def test_cli_converts_and_reports_bad_files(written, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    _, pkl, marker = written
    assert main(["convert-panohead", str(pkl), str(tmp_path / "cli")]) == 0
    assert "wrote" in capsys.readouterr().out
    assert (tmp_path / "cli.safetensors").is_file() and (tmp_path / "cli.json").is_file()
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(b"junk")
    assert main(["convert-panohead", str(bad), str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("panohair convert-panohead: error: bad.pkl is not a valid pickle")
    assert not marker.exists()
