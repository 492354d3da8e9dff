"""`panohair grow` end to end on a small grid with a random-weight student checkpoint."""

import json

import pytest
from _students import all_hair_student

from panohair.cli import main
from panohair.io.strands import read_strands


@pytest.fixture(scope="module")
def student_checkpoint(tmp_path_factory):
    return all_hair_student(tmp_path_factory.mktemp("ckpt") / "student")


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
