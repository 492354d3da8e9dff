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
])
def test_generate_bad_input_is_one_line(args, fragment, tmp_path, capsys):
    code = main(["generate", "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err
