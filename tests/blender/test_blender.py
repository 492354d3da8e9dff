"""Blender as the real client: our USD strands and PLY meshes imported by Blender (the `bpy` module,
in its own venv .venv-blender because it bundles its own pxr), checked, and rendered: the scene once
with Workbench, and one wide strand with Cycles (which draws curves at their radius) to check that
strand widths keep their size relative to the points.

`make test-blender` creates the venv and runs these; without it they are skipped.
"""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from panohair.extract.mesh import grid_axis, marching_cubes
from panohair.io.meshes import write_ply
from panohair.io.strands import PANOHEAD_METERS_PER_UNIT, Strands, write_strands

ROOT = Path(__file__).resolve().parents[2]
BLENDER_PY = ROOT / ".venv-blender" / "bin" / "python"
CHECK = Path(__file__).with_name("blender_check.py")
THICK_LENGTH, THICK_WIDTH = 0.4, 0.04  # the wide strand of the thickness check, PanoHead units

pytestmark = [
    pytest.mark.blender,
    pytest.mark.skipif(not BLENDER_PY.exists(), reason="no .venv-blender (Blender's bpy module); run `make test-blender`"),
]


def _to_blender(p: np.ndarray) -> np.ndarray:
    """Where Blender's USD importer puts our points: y-up → z-up ((x, y, z) → (x, −z, y)), scaled to
    metres by the stage's metersPerUnit."""
    return PANOHEAD_METERS_PER_UNIT * np.stack([p[:, 0], -p[:, 2], p[:, 1]], 1)


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("blender")
    rng = np.random.default_rng(0)
    n, length = 300, 24
    roots = rng.normal(size=(n, 3))
    roots = 0.2 * roots / np.linalg.norm(roots, axis=1, keepdims=True)
    t = np.linspace(0, 1, length)[None, :, None]
    pts = (roots[:, None] + t * np.array([0.0, -0.15, 0.02]) + 0.01 * np.sin(6 * t) * rng.normal(size=(n, 1, 3)))
    widths = np.broadcast_to(np.linspace(2e-3, 5e-4, length), (n, length))
    strands = Strands.from_array(pts.astype(np.float32), widths=widths.astype(np.float32))
    usd = write_strands(tmp / "strands.usdc", strands)
    ax = grid_axis(48, 0.3)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    v, f = marching_cubes(np.sqrt(x * x + y * y + z * z) - 0.2, 0.3)
    hair = (v[:, 1] > 0).astype(np.float32)
    orient = np.tile(np.array([[0.0, -1.0, 0.0]], np.float32), (len(v), 1))
    ply = write_ply(tmp / "head.ply", v, f, {"hair": hair, "orientation": orient})
    line = np.zeros((1, 50, 3), np.float32)
    line[0, :, 0] = np.linspace(-THICK_LENGTH / 2, THICK_LENGTH / 2, 50)
    thick = write_strands(tmp / "thick.usdc", Strands.from_array(line, widths=np.full((1, 50), THICK_WIDTH, np.float32)))
    png, out = tmp / "render.png", tmp / "report.json"
    r = subprocess.run([str(BLENDER_PY), str(CHECK), "--usd", str(usd), "--ply", str(ply), "--png", str(png),
                        "--json", str(out), "--ply-scale", str(PANOHEAD_METERS_PER_UNIT),
                        "--usd-thick", str(thick)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return {"strands": strands, "report": json.loads(out.read_text()), "png": png, "mesh": (v, f)}


def test_usd_strands_import_as_hair_curves_with_points_and_radii(imported):
    s, c = imported["strands"], imported["report"]["curves"]
    assert c["count"] == s.num_strands
    offsets = np.asarray(c["offsets"])
    q = np.asarray(c["points"])
    assert len(q) == s.num_points and np.all(np.diff(offsets) == s.counts[0])
    # Order may change: match strands by their root position.
    ours = [_to_blender(a) for a in s.split()]
    theirs = [q[offsets[i]:offsets[i + 1]] for i in range(len(offsets) - 1)]
    from scipy.spatial import cKDTree

    d, idx = cKDTree(np.array([a[0] for a in theirs])).query(np.array([a[0] for a in ours]))
    assert d.max() < 1e-6 and len(set(idx.tolist())) == len(ours)
    worst = max(np.abs(ours[i] - theirs[j]).max() for i, j in enumerate(idx))
    assert worst < 1e-6
    # Blender stores radius = USD width / 2 in the object's space, beside the points, and puts
    # metersPerUnit into the object's transform, which scales both (test below).
    radius = np.asarray(c["radius"])
    theirs_r = np.concatenate([radius[offsets[j]:offsets[j + 1]] for j in idx])
    np.testing.assert_allclose(theirs_r, 0.5 * s.widths, rtol=1e-5)


def test_strand_thickness_keeps_its_ratio_to_the_strand_length(imported):
    # A strand 0.4 units long and 0.04 wide, rendered from above with Cycles: the importer puts
    # metersPerUnit into the object's transform, which scales the radii with the points, so the
    # rendered width is W / (L + W) ≈ 0.091 of the rendered length (the round ends add W). Were
    # the radii left unscaled while the points shrank by 0.45, it would be 0.18.
    t = imported["report"]["thick"]
    np.testing.assert_allclose(t["object_scale"], PANOHEAD_METERS_PER_UNIT, rtol=1e-6)
    ratio = t["width_px"] / t["length_px"]
    expected = THICK_WIDTH / (THICK_LENGTH + THICK_WIDTH)
    assert abs(ratio - expected) < 2.0 / t["length_px"], t  # ± 2 px of edge pixels


def test_ply_mesh_imports_with_its_vertex_attributes(imported):
    v, f = imported["mesh"]
    m = imported["report"]["mesh"]
    assert m["vertices"] == len(v) and m["faces"] == len(f)
    assert {"hair", "orientation_0", "orientation_1", "orientation_2"} <= set(m["attributes"])


def test_ply_mesh_lines_up_with_the_usd_strands(imported):
    # The README's recipe (PLY: Forward Axis Z, Up Axis Y, Scale 0.45) puts every mesh vertex
    # where the USD importer puts a strand point at the same position: head and hair line up.
    v, _ = imported["mesh"]
    got = np.asarray(imported["report"]["mesh"]["points"])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(got).query(_to_blender(v.astype(np.float64)))
    assert d.max() < 1e-6


def test_render_is_not_empty(imported):
    im = np.asarray(Image.open(imported["png"]).convert("L"), np.float32)
    assert im.shape == (256, 256) and im.std() > 5.0
