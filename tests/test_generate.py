"""`panohair generate` end to end (small grid, few strands, random-weight student)."""

import json

import pytest
import torch
from PIL import Image

from panohair.cli import main
from panohair.io.checkpoints import save_checkpoint
from panohair.student.model import Student, StudentConfig


@pytest.fixture(scope="module")
def student_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    model = Student(StudentConfig(hidden=32))
    with torch.no_grad():  # every point hair: a random student then still has a hair volume
        model.head_hair.weight.zero_()
        model.head_hair.bias.fill_(5.0)
    path = tmp_path_factory.mktemp("ckpt") / "student"
    save_checkpoint(path, {f"student.{k}": v for k, v in model.state_dict().items()},
                    {"kind": "panohair-student", "student": model.config_dict()})
    return path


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
