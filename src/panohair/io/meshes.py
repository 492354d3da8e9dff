"""PLY meshes with per-vertex properties (binary little-endian), written atomically.

Blender, MeshLab and trimesh read these files; extra vertex properties (hair label, orientation)
travel as named float properties beside x, y, z.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from panohair.errors import InputError
from panohair.io.atomic import atomic_path


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray | None = None,
              vertex_properties: dict[str, np.ndarray] | None = None, comment: str = "") -> Path:
    """Write vertices (V, 3), faces (F, 3) and named per-vertex properties ({name: (V,) or (V, k)}).

    A property of shape (V, k) is written as k float properties name_0 … name_{k-1}; names x, y,
    z, nx, ny, nz, red, green, blue keep their usual meaning. Colours given as uint8 stay uchar.
    """
    vertices = np.asarray(vertices, np.float32)
    cols: list[tuple[str, np.ndarray]] = [("x", vertices[:, 0]), ("y", vertices[:, 1]), ("z", vertices[:, 2])]
    for name, arr in (vertex_properties or {}).items():
        arr = np.asarray(arr)
        if arr.shape[0] != len(vertices):
            raise ValueError(f"vertex property {name!r} has {arr.shape[0]} rows, expected {len(vertices)}")
        if arr.ndim == 1:
            cols.append((name, arr))
        else:
            cols += [(f"{name}_{k}", arr[:, k]) for k in range(arr.shape[1])]
    dtype = [(n, "u1" if a.dtype == np.uint8 else "<f4") for n, a in cols]
    vrec = np.empty(len(vertices), dtype=dtype)
    for n, a in cols:
        vrec[n] = a
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {line}" for line in comment.splitlines() if line]
    header.append(f"element vertex {len(vertices)}")
    header += [f"property {'uchar' if t == 'u1' else 'float'} {n}" for n, t in dtype]
    if faces is not None:
        faces = np.asarray(faces)
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        f.write(vrec.tobytes())
        if faces is not None:
            frec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
            frec["n"] = 3
            frec["v"] = faces
            f.write(frec.tobytes())
    return Path(path)


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
              "uint": "<u4", "float": "<f4", "double": "<f8", "int32": "<i4", "uint8": "u1",
              "float32": "<f4", "float64": "<f8", "int8": "i1", "uint32": "<u4"}


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray | None, dict[str, np.ndarray]]:
    """Read a binary little-endian PLY written by :func:`write_ply` (triangles only).

    Returns vertices (V, 3), faces (F, 3) or None, and the other vertex properties by name.
    Raises InputError with one line on a malformed file.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise InputError(f"{path} is not a PLY file (no 'ply' signature or header end)")
    lines = data[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise InputError(f"{path}: only binary little-endian PLY is supported")
    elements: list[tuple[str, int, list]] = []
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"] and len(parts) == 3:
            elements.append((parts[1], int(parts[2]), []))
        elif parts[:1] == ["property"] and elements:
            elements[-1][2].append(parts[1:])
    body = memoryview(data)[end + len("end_header\n"):]
    pos = 0
    verts, faces, props = None, None, {}
    try:
        for name, count, plist in elements:
            if name == "face":
                if plist != [["list", "uchar", "int", "vertex_indices"]]:
                    raise InputError(f"{path}: unsupported face layout")
                rec = np.frombuffer(body, dtype=[("n", "u1"), ("v", "<i4", (3,))], count=count, offset=pos)
                if count and (rec["n"] != 3).any():
                    raise InputError(f"{path}: only triangle faces are supported")
                faces = rec["v"].astype(np.int64)
                pos += rec.nbytes
            else:
                dt = np.dtype([(p[1], _PLY_TYPES[p[0]]) for p in plist])
                rec = np.frombuffer(body, dtype=dt, count=count, offset=pos)
                pos += rec.nbytes
                if name == "vertex":
                    verts = np.stack([rec["x"], rec["y"], rec["z"]], -1).astype(np.float32)
                    props = {n: np.array(rec[n]) for n in dt.names if n not in ("x", "y", "z")}
    except (ValueError, KeyError) as exc:
        raise InputError(f"{path}: malformed PLY body ({exc})") from None
    if verts is None:
        raise InputError(f"{path}: no vertex element")
    if faces is not None and len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise InputError(f"{path}: face indices out of range")
    return verts, faces, props
