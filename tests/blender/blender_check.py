"""Run inside Blender's Python (the `bpy` module from .venv-blender): import our exports the way a
user would, report what Blender sees as JSON, and render one PNG.

    .venv-blender/bin/python tests/blender/blender_check.py --usd S.usdc --ply M.ply --png out.png --json r.json
        [--ply-scale 0.45] [--usd-thick ONE_WIDE_STRAND.usdc]

Any failure raises, so the process exits non-zero (bpy as a module propagates exceptions; the
`blender -b --python` binary would need `--python-exit-code 1` for that).
"""

import argparse
import json
import math

import bpy
import numpy as np


def _objects_before():
    return set(bpy.data.objects)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--usd", required=True)
    ap.add_argument("--ply", required=True)
    ap.add_argument("--png", required=True)
    ap.add_argument("--json", required=True)
    ap.add_argument("--ply-scale", type=float, default=1.0,
                    help="PLY import Scale (the README's recipe: 0.45, the strands' metersPerUnit)")
    ap.add_argument("--usd-thick", default=None,
                    help="one wide straight strand along x: rendered from above with Cycles, its "
                         "length and thickness in pixels are reported")
    args = ap.parse_args()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    report = {"blender": bpy.app.version_string}

    before = _objects_before()
    bpy.ops.wm.usd_import(filepath=args.usd)
    new = [o for o in bpy.data.objects if o not in before]
    curves = [o for o in new if o.type == "CURVES"]
    if not curves:
        raise RuntimeError(f"USD import made no hair Curves object (got {[o.type for o in new]})")
    hair = curves[0]
    data = hair.data
    pos = np.zeros(len(data.points) * 3, np.float32)
    data.attributes["position"].data.foreach_get("vector", pos)
    world = np.array(hair.matrix_world)
    pos = pos.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]
    offsets = np.zeros(len(data.curves) + 1, np.int32)
    data.curve_offset_data.foreach_get("value", offsets)
    radius = None
    if "radius" in data.attributes:
        r = np.zeros(len(data.points), np.float32)
        data.attributes["radius"].data.foreach_get("value", r)
        radius = r.tolist()
    report["curves"] = {"name": hair.name, "count": len(data.curves), "points": pos.tolist(),
                        "offsets": offsets.tolist(), "radius": radius,
                        "unit_scale": bpy.context.scene.unit_settings.scale_length}

    before = _objects_before()
    # The README's recipe: Forward Axis Z, Up Axis Y, Scale = metersPerUnit of the strands.
    bpy.ops.wm.ply_import(filepath=args.ply, forward_axis="Z", up_axis="Y", global_scale=args.ply_scale)
    meshes = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not meshes:
        raise RuntimeError("PLY import made no mesh")
    mesh = meshes[0]
    co = np.zeros(len(mesh.data.vertices) * 3, np.float32)
    mesh.data.vertices.foreach_get("co", co)
    mw = np.array(mesh.matrix_world)
    co = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    report["mesh"] = {"vertices": len(mesh.data.vertices), "faces": len(mesh.data.polygons),
                      "attributes": sorted(a.name for a in mesh.data.attributes), "points": co.tolist()}

    # One render: workbench (no GPU needed), camera looking at everything imported.
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x = scene.render.resolution_y = 256
    scene.render.film_transparent = False
    cam_data = bpy.data.cameras.new("cam")
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    pts = np.concatenate([pos, co])
    centre = pts.mean(0)
    extent = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    cam.location = (centre[0], centre[1] - 2.0 * extent, centre[2] + 0.2 * extent)
    direction = centre - np.array(cam.location)
    cam.rotation_euler = (math.atan2(math.hypot(direction[0], direction[1]), -direction[2]), 0.0,
                          math.atan2(direction[0], -direction[1]) + math.pi)
    cam.rotation_euler[2] = math.atan2(-direction[0], direction[1])
    scene.camera = cam
    scene.render.filepath = args.png
    bpy.ops.render.render(write_still=True)
    if args.usd_thick:
        report["thick"] = _strand_pixels(args.usd_thick)
    with open(args.json, "w") as fh:
        json.dump(report, fh)


def _strand_pixels(path: str, size: int = 400) -> dict:
    """Import ``path`` the default way and render it with Cycles (which draws curves at their
    radius; Workbench draws hair as thin lines whatever the radius) through an orthographic
    camera looking down Blender's z: the strand's extent in pixels along and across it, and the
    object's scale."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    obj = next(o for o in bpy.data.objects if o.type == "CURVES")
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 4
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.film_transparent = True  # the strand's coverage is the alpha channel
    scene.render.image_settings.color_mode = "RGBA"
    cam_data = bpy.data.cameras.new("top")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = 0.5
    cam = bpy.data.objects.new("top", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (0.0, 0.0, 5.0)
    scene.camera = cam
    png = path + ".png"
    scene.render.filepath = png
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(png)
    alpha = np.array(img.pixels[:], np.float32).reshape(size, size, 4)[..., 3]
    ys, xs = np.nonzero(alpha > 0.5)
    if len(xs) == 0:
        raise RuntimeError("the wide strand did not render")
    return {"length_px": int(xs.max() - xs.min() + 1), "width_px": int(ys.max() - ys.min() + 1),
            "object_scale": list(obj.matrix_world.to_scale())}


if __name__ == "__main__":
    main()
