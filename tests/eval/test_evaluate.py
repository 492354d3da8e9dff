"""``panohair eval``: reproducible figures for a fixed checkpoint, one-line errors."""

import json

import pytest

from panohair.cli import main
from panohair.config import TrainConfig
from panohair.errors import InputError
from panohair.eval.evaluate import parse_seeds
from panohair.teachers.synthetic.teacher import SyntheticTeacher, SyntheticTeacherConfig
from panohair.train.trainer import Trainer


def test_parse_seeds():
    assert parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert parse_seeds("3,5,5,8") == [3, 5, 8]
    for bad in ("", "a-b", "5-3", "-4", "1,,2"):
        with pytest.raises(InputError, match="seed range"):
            parse_seeds(bad)
    # refused before the range is expanded: 0-4294967295 as a set of ints would fill the memory
    for bad in ("0-4294967296", "0-4294967295", "5,0-999999"):
        with pytest.raises(InputError, match="seed range"):
            parse_seeds(bad)
    assert parse_seeds("4294967295") == [4294967295]


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A two-step student checkpoint (trained once for the module) and its folder."""
    run = tmp_path_factory.mktemp("tiny") / "run"
    cfg = TrainConfig(out=run, steps=2, student_resolution=16, teacher_resolution=64,
                      coarse_samples=16, fine_samples=8, hidden=32, checkpoint_every=2, warmup_steps=0)
    Trainer(cfg, teacher=SyntheticTeacher(SyntheticTeacherConfig(grid_resolution=64, encode_resolution=32))).run()
    return run


def eval_args(run, seeds: str, cache) -> list[str]:
    return ["eval", "--checkpoint", str(run / "checkpoint.safetensors"), "--seeds", seeds,
            "--views", "2", "--resolution", "64", "--cache", str(cache)]


def test_eval_reproduces_its_numbers_for_a_fixed_checkpoint(tmp_path, tiny_checkpoint):
    args = eval_args(tiny_checkpoint, "1000", tmp_path / "cache")
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0  # second run reads the teacher cache
    a = json.loads((tmp_path / "a" / "metrics.json").read_text())["figures"]
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())["figures"]
    assert a == b
    assert 0.0 <= a["iou"] <= 1.0 and a["chamfer"] > 0
    assert (tmp_path / "a" / "metrics.md").read_text().startswith("| Model")
    sidecar = json.loads((tiny_checkpoint / "checkpoint.json").read_text())
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["checkpoint_sha256"] == sidecar["sha256"]


def test_an_interrupted_eval_goes_on_from_its_last_finished_seed(tmp_path, tiny_checkpoint, monkeypatch, capsys):
    """Rows are saved after every seed; a rerun with the same arguments computes only the seeds
    still missing and reports the figures of one uninterrupted run. A partial file from another
    resolution, or one that does not parse, is not reused."""
    import panohair.eval.evaluate as ev

    args = eval_args(tiny_checkpoint, "1000-1002", tmp_path / "cache")
    assert main(args + ["--out", str(tmp_path / "whole")]) == 0
    whole = json.loads((tmp_path / "whole" / "metrics.json").read_text())
    assert whole["resumed_seeds"] == [] and not (tmp_path / "whole" / ev.PARTIAL_NAME).exists()

    real, calls = ev.student_views, []

    def interrupted_after(n):
        def views(*a, **k):
            calls.append(1)
            if len(calls) > n:
                raise KeyboardInterrupt
            return real(*a, **k)
        return views

    monkeypatch.setattr(ev, "student_views", interrupted_after(2))
    assert main(args + ["--out", str(tmp_path / "cut")]) == 130  # Ctrl-C, as the CLI reports it
    partial = json.loads((tmp_path / "cut" / ev.PARTIAL_NAME).read_text())
    assert [r["seed"] for r in partial["per_seed"]] == [1000, 1001]
    assert not (tmp_path / "cut" / "metrics.json").exists()

    calls.clear()
    monkeypatch.setattr(ev, "student_views", interrupted_after(99))
    assert main(args + ["--out", str(tmp_path / "cut")]) == 0
    assert len(calls) == 1 and "resuming with 2 of 3 seeds" in capsys.readouterr().out
    resumed = json.loads((tmp_path / "cut" / "metrics.json").read_text())
    assert resumed["figures"] == whole["figures"] and resumed["per_seed"] == whole["per_seed"]
    assert resumed["resumed_seeds"] == [1000, 1001] and not (tmp_path / "cut" / ev.PARTIAL_NAME).exists()

    # another resolution's rows, and a file that does not parse, are computed afresh
    for content in (json.dumps(dict(partial, resolution=80)), "{not json"):
        (tmp_path / "cut" / ev.PARTIAL_NAME).write_text(content)
        calls.clear()
        assert main(args + ["--out", str(tmp_path / "cut")]) == 0
        assert len(calls) == 3
        assert json.loads((tmp_path / "cut" / "metrics.json").read_text())["figures"] == whole["figures"]


def test_eval_merges_runs_over_disjoint_seeds_into_the_one_run_figures(tmp_path, capsys):
    """Per-seed rows pool into the figures of one run over all seeds (over pixels and points, not
    a mean of per-seed figures), and ``eval --merge`` of two one-seed reports gives them; seeds in
    two files, another resolution, rows without the sums, junk and absent files are refused with
    one line each, and nothing is written."""
    import torch

    from panohair.eval.evaluate import evaluate
    from panohair.student.model import Student, StudentConfig

    torch.manual_seed(0)
    teacher = SyntheticTeacher(SyntheticTeacherConfig(grid_resolution=64, encode_resolution=32))
    model = Student(StudentConfig(hidden=32)).eval()
    with torch.no_grad():  # label every point hair, so L_tan and Angle3D pool over points too
        model.head_hair.bias.fill_(10.0)
    figures, rows = evaluate(model, teacher, [1000, 1001], views=2, resolution=64, cache=tmp_path / "cache")
    counts = [r["proj_count"] for r in rows]
    assert counts[0] != counts[1] and all(r["tan_count"] > 0 and r["angle_count"] > 0 for r in rows)
    assert figures.l_proj != pytest.approx(sum(r["l_proj"] for r in rows) / 2, rel=1e-6)

    config = {"checkpoint": "run/checkpoint.safetensors", "views": "2", "resolution": "64"}
    shards = []
    for i, row in enumerate(rows):
        shards.append(tmp_path / f"shard{i}.json")
        shards[-1].write_text(json.dumps({"config": dict(config, seeds=str(row["seed"])), "checkpoint_step": 1,
                                          "per_seed": [row], "seconds": 1.0}))
    assert main(["eval", "--merge", str(shards[1]), str(shards[0]), "--out", str(tmp_path / "merged")]) == 0
    merged = json.loads((tmp_path / "merged" / "metrics.json").read_text())
    assert merged["figures"] == pytest.approx(figures.to_dict(), rel=1e-12)
    assert [r["seed"] for r in merged["per_seed"]] == [1000, 1001] and merged["config"]["seeds"] == "1001,1000"
    assert merged["config"]["out"] == str(tmp_path / "merged")

    (tmp_path / "other.json").write_text(json.dumps({"config": dict(config, resolution="80"), "per_seed": [
        dict(rows[1], seed=1002)], "checkpoint_step": 1}))
    (tmp_path / "old.json").write_text(json.dumps({"config": config, "per_seed": [
        {k: v for k, v in rows[0].items() if k != "tan_sum"}]}))
    (tmp_path / "junk.json").write_text("{not json")
    (tmp_path / "list.json").write_text(json.dumps({"config": [], "per_seed": []}))
    bad = [(shards[0], shards[0]), (shards[0], tmp_path / "other.json"), (tmp_path / "old.json",),
           (tmp_path / "junk.json",), (tmp_path / "list.json",), (tmp_path / "absent.json",)]
    capsys.readouterr()
    for files in bad:
        assert main(["eval", "--merge", *map(str, files), "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(bad) and all(": error: --merge: " in line for line in err)
    for line, what in zip(err, ("seed 1000 is in both", "resolution 80", "lack the sums", "not an eval", "not an eval",
                                "does not exist")):
        assert what in line
    assert not (tmp_path / "never").exists()

    # the same path (here the default, None) at the same step, but different bytes: refused
    for name, digest in (("a", "aa" * 32), ("b", "bb" * 32)):
        report = json.loads(shards[name == "b"].read_text())
        (tmp_path / f"{name}.json").write_text(json.dumps(dict(report, checkpoint_sha256=digest)))
    assert main(["eval", "--merge", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "evaluated different checkpoints (sha256 aaaaaaaaaaaa, bbbbbbbbbbbb)" in err[0]
    # a report from before the digest was recorded merges with one that has it, which the result keeps
    assert main(["eval", "--merge", str(tmp_path / "a.json"), str(shards[1]), "--out", str(tmp_path / "kept")]) == 0
    assert json.loads((tmp_path / "kept" / "metrics.json").read_text())["checkpoint_sha256"] == "aa" * 32


def test_eval_bad_input(tmp_path, capsys):
    assert main(["eval", "--checkpoint", str(tmp_path / "missing.safetensors"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()  # nothing written for a checkpoint that does not load
    assert main(["eval", "--seeds", "x-y", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(": error: " in line for line in err)


def test_ablation_trains_and_tables_the_four_settings(tmp_path):
    from panohair.config import EvalConfig
    from panohair.eval.evaluate import run_ablation

    cfg = EvalConfig(out=tmp_path, seeds="1000", views=1, resolution=64, ablation=True, ablation_steps=1,
                     ablation_steps_per_latent=2)
    small = {"student_resolution": 16, "teacher_resolution": 64, "coarse_samples": 16, "fine_samples": 8,
             "hidden": 16, "log_every": 1, "warmup_steps": 2}
    teacher = SyntheticTeacher(SyntheticTeacherConfig(grid_resolution=64, encode_resolution=32))
    report = run_ablation(cfg, [1000], "cpu", tmp_path / "cache", tmp_path, teacher=teacher, train_overrides=small)
    assert len(report["settings"]) == 4
    table = (tmp_path / "ablation.md").read_text().splitlines()
    assert len(table) == 6 and table[2].startswith("| Multi-view | ✓") and table[5].startswith("| Single-view | ✗")
    saved = json.loads((tmp_path / "ablation" / "single_view_no_l_tan" / "checkpoint.json").read_text())
    train = saved.get("meta", saved)["train"]
    assert train["single_view"] == "True" and train["tangential"] == "False"
    assert train["steps_per_latent"] == "2"
    # One shared warm-up (2 steps), then ablation_steps of each setting on top of it.
    assert saved.get("meta", saved)["step"] == 3
    assert (tmp_path / "ablation" / "warmup" / "checkpoint.json").exists()


def test_first_entry_samples_pick_the_bracket_of_every_sample():
    """Two spheres one behind the other plus a ray starting inside one: the SDF evaluated only up
    to each ray's first entry gives find_surface the bracket, points and hits of all samples,
    with fewer evaluations."""
    import torch

    from panohair.eval.evaluate import first_entry_samples
    from panohair.geometry.cameras import orbit_poses
    from panohair.render.rays import camera_rays
    from panohair.render.surface import find_surface
    from panohair.render.volume import stratified_depths

    calls = []

    def sdf(p):  # (1, M, 3) → (1, M): a sphere at the origin and a larger one behind it
        calls.append(p.shape[1])
        a = p.norm(dim=-1) - 0.2
        b = (p - torch.tensor([0.0, 0.0, -0.5])).norm(dim=-1) - 0.3
        return torch.minimum(a, b)

    origins, dirs = camera_rays(orbit_poses(2), 24)
    origins[1, :5] = torch.tensor([0.0, 0.0, -0.5])  # these rays start inside the far sphere
    t = stratified_depths(2.25, 3.3, 64, origins.shape[:2], torch.Generator().manual_seed(0))
    t[1, :5] = torch.linspace(0.0, 1.0, 64)
    full = sdf((origins[:, :, None] + t[..., None] * dirs[:, :, None]).reshape(1, -1, 3)).reshape(t.shape)
    n_full = calls.pop()
    early = first_entry_samples(sdf, origins, dirs, t)
    assert sum(calls) < 0.9 * n_full
    fn = lambda p: sdf(p.reshape(1, -1, 3)).reshape(p.shape[:-1])  # noqa: E731
    a = find_surface(fn, origins, dirs, t, sdf=full, refine_steps=4)
    b = find_surface(fn, origins, dirs, t, sdf=early, refine_steps=4)
    assert a.hit.any() and (~a.hit).any()
    assert torch.equal(a.hit, b.hit) and torch.equal(a.points, b.points)
    entered = ((full[..., :-1] > 0) & (full[..., 1:] <= 0)).any(-1)
    assert torch.equal(early[~entered], full[~entered])  # rays that never enter: every sample


def test_student_views_of_a_tangent_plane_student_have_tangent_orientations():
    """What eval scores as L_tan: a tangent-plane student's orientations are ⟂ the normal it
    returns at every hit (0 by construction); the same weights without the flag are not."""
    import torch

    from panohair.eval.evaluate import student_views
    from panohair.geometry.cameras import standard_views
    from panohair.student.model import Student, StudentConfig

    torch.manual_seed(0)
    free = Student(StudentConfig(hidden=16))
    tangent = Student(StudentConfig(hidden=16, tangent_orientation=True))
    tangent.load_state_dict(free.state_dict())
    trigrid, cams = torch.randn(1, 3, 32, 3, 16, 16), standard_views(1000, 1)
    cos = {}
    for name, model in (("free", free), ("tangent", tangent)):
        sv = student_views(model, trigrid, cams, 24)
        hit = sv["hit"]
        assert hit.sum() > 50
        n = torch.nn.functional.normalize(sv["normal"][hit], dim=-1)
        cos[name] = (sv["orientation"][hit] * n).sum(-1).abs()
    assert cos["tangent"].max() < 1e-5 and cos["free"].mean() > 0.1
