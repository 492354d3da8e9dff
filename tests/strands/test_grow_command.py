"""`panohair grow` end to end on a small grid with a random-weight student checkpoint."""

import json

import pytest
import torch

from panohair.cli import main
from panohair.io.checkpoints import save_checkpoint
from panohair.io.strands import read_strands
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


def test_grow_writes_strand_files_that_read_back(tmp_path, student_checkpoint, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    out = tmp_path / "g"
    assert main(["grow", "--seed", "3", "--resolution", "96", "--strands", "300", "--points", "32",
                 "--checkpoint", str(student_checkpoint), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    n = report["strands"]["count"]
    assert n == 300
    for name in report["strands"]["files"]:
        s = read_strands(out / name)
        assert s.num_strands == n and s.num_points == n * 32
    for stage in ("fields", "roots", "grow", "optimize"):
        assert stage in report["timings_seconds"]


@pytest.mark.parametrize("args, fragment", [(["--strands", "0"], "--strands 0"), (["--points", "1"], "--points 1")])
def test_grow_bad_counts_are_one_line(args, fragment, tmp_path, student_checkpoint, capsys):
    code = main(["grow", "--checkpoint", str(student_checkpoint), "--out", str(tmp_path / "x"), *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err
