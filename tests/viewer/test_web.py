"""``panohair view``: the viser scene built from an output folder, bad folders, and (marked
``viewer``) headless Chromium as the real client, checked through what its WebGL canvas draws.

`make test-viewer` installs Debian's chromium and runs the browser test; without it, it is skipped.
"""

import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest
from _students import all_hair_student
from PIL import Image

from panohair.cli import main
from panohair.extract.mesh import grid_axis, marching_cubes
from panohair.io.meshes import write_ply
from panohair.io.strands import Strands, write_strands
from panohair.viewer.web import serve

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture
def small_dir(tmp_path):
    """A head sphere with hair on top, its hair surface, 50 strands; no hair volume."""
    ax = grid_axis(32, 0.3)
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    v, f = marching_cubes(np.sqrt(x * x + y * y + z * z) - 0.2, 0.3)
    props = {"hair": (v[:, 1] > 0).astype(np.float32), "orientation": np.tile([[0.0, -1.0, 0.0]], (len(v), 1))}
    write_ply(tmp_path / "head.ply", v, f, props)
    write_ply(tmp_path / "hair_surface.ply", v * 1.05, f, props)
    t = np.linspace(0, 1, 8)[None, :, None]
    roots = np.random.default_rng(0).normal(size=(50, 1, 3))
    write_strands(tmp_path / "strands.ply", Strands.from_array(
        (0.2 * roots / np.linalg.norm(roots, axis=-1, keepdims=True) + t * [0.0, -0.1, 0.0]).astype(np.float32)))
    return tmp_path


def test_serve_builds_one_toggleable_node_per_present_layer(small_dir):
    viewer = serve(small_dir, port=0, max_strands=10)
    try:
        assert list(viewer.layers) == ["head", "hair_surface", "strands"]
        assert list(viewer.toggles) == list(viewer.layers)
        assert any("hair_volume" in n for n in viewer.notes)
        assert viewer.layers["strands"].points.shape == (10 * 7, 2, 3)  # the max_strands subset
        for name, node in viewer.layers.items():
            assert node.visible
            viewer.toggles[name].value = False  # what a click in the browser does
            assert not node.visible, name
            viewer.toggles[name].value = True
            assert node.visible, name
        assert viewer.url == f"http://127.0.0.1:{viewer.server.get_port()}/"
    finally:
        viewer.stop()


@pytest.mark.parametrize("make, fragment", [
    (lambda p: p / "missing", "is not a folder"),
    (lambda p: p, "nothing to view"),
])
def test_bad_folder_is_one_line_and_status_2(make, fragment, tmp_path, capsys):
    code = main(["view", str(make(tmp_path)), "--port", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and fragment in err[0], err


def _settled_render(server, deadline: float) -> np.ndarray:
    """A connected client's canvas (H, W, 4) once two renders in a row agree: meshes arrive as GLBs
    that the browser parses asynchronously, so the first frames may miss them. A request that gets
    no frame (seen once in a few runs, right after the page connects) is asked again."""
    prev = None
    while time.monotonic() < deadline:
        clients = list(server.get_clients().values())
        if not clients:
            time.sleep(0.2)
            continue
        try:
            img = clients[-1].get_render(300, 400, transport_format="png",
                                         timeout=min(15.0, max(deadline - time.monotonic(), 1.0)))
        except TimeoutError:
            prev = None
            continue
        if prev is not None and np.array_equal(prev, img):
            return img
        prev = img
    pytest.fail("the browser's canvas did not settle in time")


@pytest.mark.viewer
@pytest.mark.slow
@pytest.mark.skipif(not os.access(CHROMIUM, os.X_OK), reason="no chromium (Debian package); run `make test-viewer`")
def test_headless_chromium_draws_the_generated_head(tmp_path, monkeypatch):
    monkeypatch.setenv("PANOHAIR_PROGRESS", "0")
    out = tmp_path / "gen"
    assert main(["generate", "--seed", "2", "--resolution", "64", "--strands", "200", "--points", "16",
                 "--preview-resolution", "64", "--checkpoint", str(all_hair_student(tmp_path / "student")),
                 "--out", str(out)]) == 0
    viewer = serve(out, port=0)
    assert list(viewer.layers) == ["head", "hair_surface", "hair_volume", "strands"]
    # Software WebGL (SwiftShader): no GPU on CI; Chromium wants the opt-in flag for it.
    browser = subprocess.Popen(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", f"--user-data-dir={tmp_path / 'chromium'}",
         "--window-size=800,600", "--remote-debugging-port=0", viewer.url],  # the port keeps it open
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not viewer.server.get_clients():
            assert time.monotonic() < deadline and browser.poll() is None, "chromium never connected"
            time.sleep(0.2)
        shown = _settled_render(viewer.server, deadline)
        Image.fromarray(shown).save(tmp_path / "shown.png")  # to look at: pytest --basetemp=DIR
        for box in viewer.toggles.values():
            box.value = False
        hidden = _settled_render(viewer.server, deadline)
    finally:
        os.killpg(browser.pid, signal.SIGTERM)  # its own session: the renderer and GPU processes too
        browser.wait(10)
        viewer.stop()
    drawn, empty = shown[..., 3] > 0, hidden[..., 3] > 0  # the background is transparent
    assert drawn.mean() > 0.05 and empty.mean() < 1e-3, (drawn.mean(), empty.mean())
    # The hair surface (all of this student's head) in its orientation colours, not grey or skin.
    rgb = shown[..., :3].astype(int)
    saturated = drawn & (rgb.max(-1) - rgb.min(-1) > 80)
    assert saturated.mean() > 0.03, saturated.mean()
