"""`panohair interpolate` on a small grid with a random-weight student."""

import json

import pytest
import torch
from _students import all_hair_student

from panohair.cli import main
from panohair.interpolate import interpolated_latents


def test_interpolated_latents_are_on_the_segment():
    a, b = torch.zeros(1, 512), torch.ones(1, 512)
    z = interpolated_latents(a, b, 5)
    assert z.shape == (5, 512)
    torch.testing.assert_close(z[0], a[0])
    torch.testing.assert_close(z[-1], b[0])
    torch.testing.assert_close(z[2], torch.full((512,), 0.5))


@pytest.mark.slow
def test_interpolate_writes_steps_and_a_contact_sheet(tmp_path, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    ckpt = all_hair_student(tmp_path / "student", hidden=16)
    out = tmp_path / "i"
    assert main(["interpolate", "--seeds", "3", "7", "--steps", "2", "--resolution", "64", "--strands", "50",
                 "--points", "16", "--preview-resolution", "64", "--checkpoint", str(ckpt), "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert [s["step"] for s in report["steps"]] == [0, 1]
    assert (out / "contact_sheet.png").exists() and (out / "step_01" / "hair_volume.ply").exists()


def test_interpolate_needs_two_seeds(tmp_path, capsys):
    assert main(["interpolate", "--seeds", "3", "--out", str(tmp_path)]) == 2
    assert "two seeds" in capsys.readouterr().err
