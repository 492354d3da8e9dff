"""`panohair generate` end to end (small grid, few strands, random-weight student)."""

import json

import pytest
from _students import all_hair_student
from PIL import Image

from panohair.cli import main


@pytest.fixture(scope="module")
def student_checkpoint(tmp_path_factory):
    return all_hair_student(tmp_path_factory.mktemp("ckpt") / "student")


@pytest.mark.slow
def test_generate_writes_everything_design_md_lists(tmp_path, student_checkpoint, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    out = tmp_path / "gen"
    assert main(["generate", "--seed", "2", "--resolution", "64", "--strands", "200", "--points", "16",
                 "--preview-resolution", "64", "--checkpoint", str(student_checkpoint), "--out", str(out)]) == 0
    for name in ("head.ply", "hair_surface.ply", "hair_volume.ply", "strands.hair", "strands.usdc",
                 "strands.ply", "report.json"):
        assert (out / name).stat().st_size > 0, name
    report = json.loads((out / "report.json").read_text())
    assert report["strands"]["count"] == 200
    for rel in report["previews"]:
        im = Image.open(out / rel)
        assert im.size == (4 * 64 + 5 * 4, 64 + 2 * 4)  # one row of four views
        lo, hi = im.convert("L").getextrema()
        assert hi - lo > 20, rel  # not a blank image
    assert report["total_seconds"] > 0 and "previews" in report["timings_seconds"]


@pytest.mark.parametrize("args, fragment", [
    (["--teacher", "stylegan"], "unknown teacher 'stylegan'"),
    (["--strands", "0"], "--strands 0"),
    (["--checkpoint", "/nonexistent/ckpt"], "nonexistent"),
    (["--seeds", "5-2"], "seed range '5-2' is malformed"),
])
def test_generate_bad_input_is_one_line(args, fragment, tmp_path, capsys):
    code = main(["generate", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err


def test_batch_shards_cover_every_seed_once():
    from panohair.generate import batch_shard

    seeds = list(range(10, 33))
    for world in (1, 2, 3, 8):
        shards = [batch_shard(seeds, r, world) for r in range(world)]
        assert sorted(s for shard in shards for s in shard) == seeds
        assert max(map(len, shards)) - min(map(len, shards)) <= 1


@pytest.mark.slow
def test_batch_mode_takes_its_share_and_resumes(tmp_path, student_checkpoint, monkeypatch):
    """As process 1 of 2 (what torchrun sets), --seeds 2,3 generates seed 3 only; again, nothing."""
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    out = tmp_path / "batch"
    args = ["generate", "--seeds", "2,3", "--resolution", "48", "--strands", "50", "--points", "8",
            "--preview-resolution", "64", "--checkpoint", str(student_checkpoint), "--out", str(out)]
    assert main(args) == 0
    assert (out / "seed_0003" / "strands.usdc").exists() and not (out / "seed_0002").exists()
    first = json.loads((out / "batch_rank1.json").read_text())
    assert first["generated"] == [3] and first["seeds"] == [3]
    assert main(args) == 0
    again = json.loads((out / "batch_rank1.json").read_text())
    assert again["generated"] == [] and again["skipped_existing"] == [3]


@pytest.mark.slow
def test_generate_runs_on_a_converted_panohead_checkpoint(tmp_path, student_checkpoint, monkeypatch):
    """--teacher panohead with a converted (random-weight, reduced-channel) checkpoint, end to end."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent / "teachers" / "panohead"))
    from _panohead_helpers import official_checkpoint, small_generator, small_init_kwargs, write_official_pickle

    from panohair.teachers.panohead.convert import convert_checkpoint

    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    pkl = write_official_pickle(tmp_path / "ph.pkl", official_checkpoint(
        small_generator(7), small_init_kwargs(), tmp_path / "M", with_training_state=False))
    converted = convert_checkpoint(pkl, tmp_path / "ph")
    out = tmp_path / "gen"
    assert main(["generate", "--teacher", "panohead", "--teacher-checkpoint", str(converted), "--seed", "1",
                 "--resolution", "48", "--strands", "50", "--points", "8", "--preview-resolution", "64",
                 "--checkpoint", str(student_checkpoint), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["strands"]["count"] == 50 and (out / "previews" / "teacher.png").exists()
