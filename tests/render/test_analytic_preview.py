"""End to end through the rendering core: cameras → volume rendering → surface → Plücker → Gabor."""

import json

import pytest

from panohair.cli import main
from panohair.config import AnalyticPreviewConfig
from panohair.errors import InputError
from panohair.render.analytic_preview import run


def test_gabor_on_the_rendered_stripes_agrees_with_the_projected_true_orientation(tmp_path):
    report = run(AnalyticPreviewConfig(out=tmp_path, views=2, resolution=128, seed=1))
    for view in report["views"]:
        assert view["overlap_with_first"] > 0.7
        assert view["confident_share"] > 0.25
        assert view["gabor_vs_true_median_deg"] < 3.0
    files = {p.name for p in tmp_path.iterdir()}
    assert {"report.json", "contact_sheet.png", "orientation_legend.png", "view1_orientation_gabor.png"} <= files
    assert not [f for f in files if ".tmp" in f]  # atomic writes leave nothing half-written
    assert json.loads((tmp_path / "report.json").read_text())["views"] == report["views"]


def test_bad_resolution_is_refused(tmp_path, capsys):
    with pytest.raises(InputError, match="resolution 8 is out of range"):
        run(AnalyticPreviewConfig(out=tmp_path, resolution=8))
    assert main(["preview-analytic", "--out", str(tmp_path), "--device", "nodevice"]) == 2
    assert "device 'nodevice' is not available" in capsys.readouterr().err
