"""PLY meshes with per-vertex properties (binary little-endian), written atomically.

Blender, MeshLab and trimesh read these files; extra vertex properties (hair label, orientation)
travel as named float properties beside x, y, z.

The PLY header helpers (:func:`ply_header`, :func:`parse_ply_header`, :func:`ply_record_dtype`)
are shared with the strand polylines of :mod:`panohair.io.strands`, so that both file kinds agree
on one header dialect and one set of checks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from panohair.errors import InputError
from panohair.io.atomic import atomic_path

PLY_TYPES: dict[str, str] = {
    "char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
    "float": "<f4", "double": "<f8", "int32": "<i4", "uint8": "u1", "float32": "<f4",
    "float64": "<f8", "int8": "i1", "uint32": "<u4", "int16": "<i2", "uint16": "<u2",
}
"""PLY scalar type names (both spellings of the PLY description) → little-endian numpy dtypes."""

_PLY_FORMAT = "format binary_little_endian 1.0"
_PLY_END = b"end_header\n"


@dataclass(frozen=True)
class PlyElement:
    """One ``element`` of a PLY header: its name, its count and its property declarations.

    ``properties`` holds the words after ``property`` on each line, e.g. ``("float", "x")`` or
    ``("list", "uchar", "int", "vertex_indices")``.
    """

    name: str
    count: int
    properties: tuple[tuple[str, ...], ...]


def ply_header(elements: Sequence[tuple[str, int, Sequence[str]]], comment: str = "") -> bytes:
    """The header of a binary little-endian PLY file, ``end_header`` line included.

    ``elements`` lists (name, count, property declarations such as "float x" or
    "list uchar int vertex_indices"); each line of ``comment`` becomes one ``comment`` line.
    """
    lines = ["ply", _PLY_FORMAT]
    lines += [f"comment {line}" for line in comment.splitlines() if line]
    for name, count, props in elements:
        lines.append(f"element {name} {int(count)}")
        lines += [f"property {p}" for p in props]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def parse_ply_header(data: bytes, path: Path) -> tuple[list[PlyElement], int]:
    """Parse the header of binary little-endian PLY bytes; return its elements and the body offset.

    Raises a one-line InputError naming ``path`` on a missing signature or header end, another
    format (ASCII, big-endian), a malformed element line, a negative count or a property before
    any element.
    """
    end = data.find(_PLY_END)
    if not data.startswith(b"ply\n") or end < 0:
        raise InputError(f"{path} is not a PLY file (no 'ply' signature or header end)")
    lines = data[:end].decode("ascii", "replace").splitlines()
    if _PLY_FORMAT not in lines:
        raise InputError(f"{path}: only binary little-endian PLY is supported")
    elements: list[tuple[str, int, list[tuple[str, ...]]]] = []
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"]:
            if len(parts) != 3 or not parts[2].isdigit():
                raise InputError(f"{path}: malformed PLY element line {line.strip()[:60]!r}")
            elements.append((parts[1], int(parts[2]), []))
        elif parts[:1] == ["property"]:
            if not elements:
                raise InputError(f"{path}: PLY property before any element")
            elements[-1][2].append(tuple(parts[1:]))
    return [PlyElement(n, c, tuple(p)) for n, c, p in elements], end + len(_PLY_END)


def ply_record_dtype(element: PlyElement, path: Path) -> np.dtype:
    """The numpy record dtype of an element made of scalar properties only.

    Raises InputError for list properties (their size is data dependent), unknown types,
    malformed declarations and repeated names.
    """
    fields = []
    for decl in element.properties:
        if len(decl) != 2 or decl[0] not in PLY_TYPES:
            raise InputError(f"{path}: unsupported property {' '.join(decl)[:60]!r} in PLY element "
                             f"{element.name[:60]!r}")
        fields.append((decl[1], PLY_TYPES[decl[0]]))
    try:
        return np.dtype(fields)
    except (ValueError, TypeError) as exc:
        raise InputError(f"{path}: bad properties in PLY element {element.name[:60]!r} ({exc})") from None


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
    elements: list[tuple[str, int, Sequence[str]]] = [
        ("vertex", len(vertices), [f"{'uchar' if t == 'u1' else 'float'} {n}" for n, t in dtype])]
    if faces is not None:
        faces = np.asarray(faces)
        elements.append(("face", len(faces), ["list uchar int vertex_indices"]))
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        f.write(ply_header(elements, comment))
        f.write(vrec.tobytes())
        if faces is not None:
            frec = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
            frec["n"] = 3
            frec["v"] = faces
            f.write(frec.tobytes())
    return Path(path)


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
    elements, start = parse_ply_header(data, path)
    body = memoryview(data)[start:]
    pos = 0
    verts, faces, props = None, None, {}
    try:
        for el in elements:
            if el.name == "face":
                if el.properties != (("list", "uchar", "int", "vertex_indices"),):
                    raise InputError(f"{path}: unsupported face layout")
                rec = np.frombuffer(body, dtype=[("n", "u1"), ("v", "<i4", (3,))], count=el.count, offset=pos)
                if el.count and (rec["n"] != 3).any():
                    raise InputError(f"{path}: only triangle faces are supported")
                faces = rec["v"].astype(np.int64)
                pos += rec.nbytes
            else:
                dt = ply_record_dtype(el, path)
                rec = np.frombuffer(body, dtype=dt, count=el.count, offset=pos)
                pos += rec.nbytes
                if el.name == "vertex":
                    verts = np.stack([rec["x"], rec["y"], rec["z"]], -1).astype(np.float32)
                    props = {n: np.array(rec[n]) for n in dt.names if n not in ("x", "y", "z")}
    except (ValueError, KeyError) as exc:
        raise InputError(f"{path}: malformed PLY body ({exc})") from None
    if verts is None:
        raise InputError(f"{path}: no vertex element")
    if faces is not None and len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise InputError(f"{path}: face indices out of range")
    return verts, faces, props
