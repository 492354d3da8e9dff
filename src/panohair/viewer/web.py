"""``panohair view DIR``: a 3D web viewer (viser) of what ``generate``, ``invert`` and ``grow`` write.

The PNG previews show four fixed views and Blender is a heavy install; this serves the folder's
meshes and strands to any browser, to orbit around and toggle layer by layer. Layers, each with a
checkbox in the GUI panel (a layer whose file is missing is skipped with a note):

* ``head.ply``: skin-coloured, hair-brown where its per-vertex ``hair`` label is ≥ 0.5 (the colours
  of the ``hair_mask`` preview).
* ``hair_surface.ply`` and the strands: coloured by 3D orientation as ``|o|`` → RGB (x red, y green,
  z blue, a direction and its opposite alike). The previews' colour wheel
  (:func:`panohair.geometry.projection.angle_to_rgb`) colours the orientation *projected into a
  camera*, so it changes with the view and cannot be baked into a 3D scene; ``|o|`` does not.
* ``hair_volume.ply``: semi-transparent hair brown, so the head shows through.
* strands from ``strands.ply``, else ``strands.hair``, else ``strands.usdc``: at most
  ``max_strands`` of them (a seeded random subset), as line segments, so the browser stays fast.

The scene is in our world frame (y up, the face toward +z); the initial camera looks at the face.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panohair.config import ViewConfig
from panohair.errors import InputError, require
from panohair.io.meshes import read_ply

__all__ = ["Viewer", "run", "serve"]

SKIN = np.array([226, 186, 160], np.uint8)
HAIR = np.array([140, 84, 46], np.uint8)  # panohair.generate.HAIR_COLOUR × 255
STRAND_FILES = ("strands.ply", "strands.hair", "strands.usdc")  # the first present is read; USD last (pxr)


@dataclass
class Viewer:
    """A running viewer: the viser server, its scene nodes and GUI checkboxes by layer name."""

    server: Any  # viser.ViserServer (imported lazily: viser is only needed by this command)
    layers: dict[str, Any] = field(default_factory=dict)
    toggles: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}/"

    def stop(self) -> None:
        self.server.stop()


def _direction_rgb(d: np.ndarray) -> np.ndarray:
    """(…, 3) directions → uint8 RGB |d̂| (sign-free, so ±o share a colour)."""
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    return np.round(255 * np.abs(d) / np.maximum(n, 1e-12)).astype(np.uint8)


def _linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB uint8 → linear uint8: viser hands per-vertex colours to three.js as linear RGB (glTF's
    convention) and three.js encodes them to sRGB on screen, so without this they wash out."""
    return np.round(255 * (rgb / 255.0) ** 2.2).astype(np.uint8)


def _orientation(props: dict[str, np.ndarray], count: int) -> np.ndarray:
    if all(f"orientation_{k}" in props for k in range(3)):
        return np.stack([props[f"orientation_{k}"] for k in range(3)], -1)
    return np.tile(np.float32([0, -1, 0]), (count, 1))  # none stored: as if hanging down


def _segments(path: Path, max_strands: int) -> np.ndarray:
    """(S, 2, 3) line segments of at most ``max_strands`` strands of the file, chosen at random."""
    from panohair.io.strands import read_strands

    strands = read_strands(path).split()
    if len(strands) > max_strands:  # seeded: the same subset every time the folder is viewed
        keep = np.random.default_rng(0).choice(len(strands), max_strands, replace=False)
        strands = [strands[i] for i in np.sort(keep)]
    segs = [np.stack([s[:-1], s[1:]], 1) for s in strands if len(s) > 1]
    return np.concatenate(segs) if segs else np.zeros((0, 2, 3), np.float32)


def _load(folder: Path, max_strands: int) -> tuple[dict[str, Callable[[Any], Any]], list[np.ndarray], list[str]]:
    """Read every layer before any server starts (so bad files fail fast): layer name → a function
    adding it to a viser scene, the point sets (for the camera) and notes on skipped layers."""
    layers: dict[str, Callable[[Any], Any]] = {}
    points: list[np.ndarray] = []
    notes: list[str] = []

    def mesh(name: str) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]] | None:
        path = folder / f"{name}.ply"
        if not path.is_file():
            notes.append(f"no {path.name}: layer {name!r} skipped")
            return None
        v, f, props = read_ply(path)
        if f is None or not len(f):
            notes.append(f"{path.name} has no faces: layer {name!r} skipped")
            return None
        points.append(v)
        return v, f, props

    def coloured(name: str, v: np.ndarray, f: np.ndarray, rgb: np.ndarray) -> Callable[[Any], Any]:
        import trimesh  # a viser dependency; its GLB export carries per-vertex colours

        alpha = np.full((len(v), 1), 255, np.uint8)
        tm = trimesh.Trimesh(v, f, vertex_colors=np.concatenate([_linear(rgb), alpha], 1), process=False)
        return lambda scene: scene.add_mesh_trimesh(f"/{name}", tm)

    if (m := mesh("head")) is not None:
        v, f, props = m
        hair = props.get("hair", np.zeros(len(v), np.float32)) >= 0.5
        layers["head"] = coloured("head", v, f, np.where(hair[:, None], HAIR, SKIN))
    if (m := mesh("hair_surface")) is not None:
        v, f, props = m
        layers["hair_surface"] = coloured("hair_surface", v, f, _direction_rgb(_orientation(props, len(v))))
    if (m := mesh("hair_volume")) is not None:
        v, f, _ = m
        layers["hair_volume"] = lambda scene, v=v, f=f: scene.add_mesh_simple(
            "/hair_volume", v, f, color=tuple(int(c) for c in HAIR), opacity=0.35, side="double")
    path = next((folder / n for n in STRAND_FILES if (folder / n).is_file()), None)
    if path is None:
        notes.append(f"no {' / '.join(STRAND_FILES)}: layer 'strands' skipped")
    elif len(segs := _segments(path, max_strands)):
        points.append(segs.reshape(-1, 3))
        colours = np.repeat(_linear(_direction_rgb(segs[:, 1] - segs[:, 0]))[:, None], 2, 1)
        layers["strands"] = lambda scene: scene.add_line_segments(
            "/strands", segs, colours, thickness=1.5, thickness_units="screen")
    else:
        notes.append(f"{path.name} has no strand with two points: layer 'strands' skipped")
    return layers, points, notes


def serve(dir: Path, host: str = "127.0.0.1", port: int = 8080, max_strands: int = 5000) -> Viewer:
    """Start a viser server showing the output folder ``dir`` and return at once (it serves from a
    background thread until :meth:`Viewer.stop`). ``port`` 0 takes a free port. Raises InputError
    when ``dir`` is not a folder or holds none of the layers' files."""
    folder = Path(dir)
    require(folder.is_dir(), f"{folder} is not a folder (give an output folder of generate, invert or grow)")
    require(max_strands >= 1, f"--max-strands {max_strands} must be at least 1")
    require(0 <= port <= 65535, f"--port {port} is out of range [0, 65535]")
    layers, points, notes = _load(folder, max_strands)
    if not layers:
        raise InputError(f"{folder} holds none of head.ply, hair_surface.ply, hair_volume.ply, "
                         f"{', '.join(STRAND_FILES)}: nothing to view")
    for note in notes:
        print(f"panohair view: {note}")

    import viser

    server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+y")
    # Look at the face (+z) from slightly above, framing everything that was loaded.
    pts = np.concatenate(points)
    lo, hi = pts.min(0), pts.max(0)
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2
    fov = np.deg2rad(40.0)  # narrower than viser's 75°: less perspective distortion of a face
    server.initial_camera.fov = float(fov)
    server.initial_camera.look_at = tuple(centre)
    server.initial_camera.position = tuple(centre + radius / np.tan(fov / 2) * np.array([0.0, 0.26, 0.97]))
    viewer = Viewer(server, notes=notes)
    with server.gui.add_folder("Layers"):
        for name, add in layers.items():
            node = viewer.layers[name] = add(server.scene)
            box = viewer.toggles[name] = server.gui.add_checkbox(name.replace("_", " "), True)
            # Default argument: bind this layer's node, not the loop variable's last value.
            box.on_update(lambda event, node=node: setattr(node, "visible", event.target.value))
    return viewer


def run(cfg: ViewConfig) -> None:
    """``panohair view``: serve until Ctrl-C."""
    viewer = serve(cfg.dir, cfg.host, cfg.port, cfg.max_strands)
    print(f"panohair view: {', '.join(viewer.layers)} of {cfg.dir} at {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:  # the normal way out, not an interruption of work
        pass
    finally:
        viewer.stop()
