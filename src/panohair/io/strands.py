"""Hair strands and their file formats, written atomically and read defensively.

Formats (facts in ``reference/strands_and_scalp.md`` §6):

========================  ==========  ======  ======  =======================================
format                    suffix      widths  colours strand structure
========================  ==========  ======  ======  =======================================
Cem Yuksel hair           ``.hair``   yes     yes     segments array or the header default
USC-HairSalon             ``.data``   no      no      a point count before every strand
USD BasisCurves           ``.usda``,  yes     yes     ``curveVertexCounts``
                          ``.usdc``
PLY polylines             ``.ply``    yes     no      ``edge`` element (+ ``strand_id``)
========================  ==========  ======  ======  =======================================

Every file we write is in our world frame (PanoHead's: y up, the face toward +z, PanoHead units,
see ``DESIGN.md``); no format but USD can say so in a machine-readable way, so the ``.hair`` info
field and the PLY header comments say it in words. Widths are always full widths (diameters), the
USD convention; Blender's curve radius is half of them.

Readers return :class:`Strands` or raise a one-line :class:`~panohair.errors.InputError` that
names the file and the problem. Binary readers check every size against the file size before
they allocate, so that a corrupt count can neither exhaust memory nor run past the data.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from panohair.errors import InputError
from panohair.io.atomic import atomic_path, write_bytes
from panohair.io.meshes import parse_ply_header, ply_header, ply_record_dtype

PANOHEAD_METERS_PER_UNIT = 0.45
"""Metres per PanoHead world unit (an estimate; PanoHead states no metric scale).

An adult head is about 15 cm wide (ear to ear, above the ears) and 19 cm deep; heads in PanoHead's
frame (and our synthetic teacher's, cranium 0.32–0.38 × 0.38–0.44 units) are about 0.34 × 0.42
units, so one unit is about 0.45 m. USD files carry it as ``metersPerUnit``.
"""

DEFAULT_STRAND_WIDTH = 8e-5 / PANOHEAD_METERS_PER_UNIT
"""Full width (diameter) of a human hair, 80 µm, in PanoHead units (≈ 1.8e-4).

Written where a format needs a width and the strands carry none (the ``.hair`` header default,
USD ``widths`` with constant interpolation). Renderers of 10k-strand grooms may want wider strands.
"""

FRAME_NOTE = "y up, face toward +z, PanoHead units"

_INT32_MAX = 2**31 - 1


# --------------------------------------------------------------------------------------------
# Data model
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Strands:
    """A set of hair strands (polylines), stored flat.

    Fields (after construction; inputs are converted and checked):

    * ``points`` (P, 3) float32 — all strand points, strand after strand, root first.
    * ``counts`` (N,) int64 — points per strand, ≥ 0, summing to P.
    * ``widths`` (P,) float32 or None — full width (diameter) at each point, ≥ 0, in world units.
    * ``colors`` (N, 3) float32 or None — one linear RGB colour per strand.

    Equal-length strands may also be given as ``Strands(points (N, L, 3))`` with ``counts``
    omitted (widths then (N, L) or (P,)); :meth:`from_array` says the same thing explicitly.
    Invalid input (shapes, non-integer or negative counts, counts that do not add up, non-finite
    points, widths or colours, negative widths) raises InputError. Arrays that already have the
    right dtype and layout are kept without a copy (they alias the caller's arrays).
    """

    points: np.ndarray
    counts: np.ndarray | None = None
    widths: np.ndarray | None = None
    colors: np.ndarray | None = None

    def __post_init__(self) -> None:
        pts = np.asarray(self.points)
        widths = None if self.widths is None else np.asarray(self.widths)
        if pts.ndim == 3 and pts.shape[2] == 3:
            n, length = pts.shape[:2]
            counts = np.full(n, length, np.int64)
            if self.counts is not None and not np.array_equal(np.asarray(self.counts), counts):
                raise InputError(f"counts disagree with points of shape {pts.shape}")
            pts = pts.reshape(n * length, 3)
            if widths is not None and widths.ndim == 2:
                widths = widths.reshape(-1)
        elif pts.ndim == 2 and pts.shape[1] == 3:
            if self.counts is None:
                raise InputError("flat strand points (P, 3) need counts (N,)")
            counts = np.asarray(self.counts)
            if counts.size == 0:
                counts = counts.astype(np.int64).reshape(0)
        else:
            raise InputError(f"strand points must be (P, 3) or (N, L, 3), got shape {pts.shape}")
        if counts.ndim != 1 or not (np.issubdtype(counts.dtype, np.integer) or counts.size == 0):
            raise InputError(f"strand counts must be a 1-D integer array, got {counts.dtype} {counts.shape}")
        counts = counts.astype(np.int64)
        if counts.size and counts.min() < 0:
            raise InputError(f"strand {int(np.argmin(counts))} has a negative point count")
        if int(counts.sum()) != len(pts):
            raise InputError(f"strand counts add up to {int(counts.sum())} points, not {len(pts)}")
        pts = np.ascontiguousarray(pts, np.float32)
        bad = ~np.isfinite(pts).all(axis=1)
        if bad.any():
            raise InputError(f"strand {_strand_of(counts, int(np.argmax(bad)))} has a non-finite point")
        if widths is not None:
            widths = np.ascontiguousarray(widths, np.float32)
            if widths.shape != (len(pts),):
                raise InputError(f"widths must have shape ({len(pts)},), got {widths.shape}")
            bad = ~(np.isfinite(widths) & (widths >= 0))
            if bad.any():
                raise InputError(f"strand {_strand_of(counts, int(np.argmax(bad)))} has a negative "
                                 "or non-finite width")
        colors = self.colors
        if colors is not None:
            colors = np.ascontiguousarray(colors, np.float32)
            if colors.shape != (len(counts), 3):
                raise InputError(f"colors must have shape ({len(counts)}, 3), got {colors.shape}")
            if not np.isfinite(colors).all():
                raise InputError("strand colours must be finite")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "widths", widths)
        object.__setattr__(self, "colors", colors)

    # --- constructors -----------------------------------------------------------------------

    @classmethod
    def from_array(cls, points: np.ndarray, widths: np.ndarray | None = None,
                   colors: np.ndarray | None = None) -> Strands:
        """Equal-length strands from points (N, L, 3), widths (N, L) or None, colours (N, 3)."""
        points = np.asarray(points)
        if points.ndim != 3 or points.shape[2] != 3:
            raise InputError(f"from_array needs points (N, L, 3), got shape {points.shape}")
        return cls(points, None, widths, colors)

    @classmethod
    def from_list(cls, strands: Sequence[np.ndarray], widths: Sequence[np.ndarray] | None = None,
                  colors: np.ndarray | None = None) -> Strands:
        """Strands of any lengths from a list of (n_i, 3) arrays (and (n_i,) widths); see split()."""
        counts = np.array([len(s) for s in strands], np.int64)
        pts = np.concatenate([np.asarray(s, np.float32).reshape(-1, 3) for s in strands]) \
            if len(strands) else np.zeros((0, 3), np.float32)
        w = None
        if widths is not None:
            w = np.concatenate([np.asarray(x, np.float32).reshape(-1) for x in widths]) \
                if len(widths) else np.zeros(0, np.float32)
        return cls(pts, counts, w, colors)

    # --- views ------------------------------------------------------------------------------

    @property
    def num_strands(self) -> int:
        """N, the number of strands."""
        return len(self.counts)

    @property
    def num_points(self) -> int:
        """P, the number of points of all strands together."""
        return len(self.points)

    @property
    def offsets(self) -> np.ndarray:
        """(N + 1,) int64: strand i is points[offsets[i]:offsets[i + 1]]."""
        return np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)

    @property
    def uniform_length(self) -> int | None:
        """L when every strand has L points (0 for no strands), else None."""
        if self.num_strands == 0:
            return 0
        first = int(self.counts[0])
        return first if bool((self.counts == first).all()) else None

    def split(self) -> list[np.ndarray]:
        """Per-strand points: a list of N views (n_i, 3) into ``points``."""
        if self.num_strands == 0:
            return []
        return np.split(self.points, self.offsets[1:-1])

    def as_array(self) -> np.ndarray:
        """Points as (N, L, 3) (a view); InputError when strand lengths differ."""
        length = self.uniform_length
        if length is None:
            raise InputError("strands have different point counts; use split() or counts")
        return self.points.reshape(self.num_strands, length, 3)

    def strand_index(self) -> np.ndarray:
        """(P,) int64: the strand each point belongs to."""
        return np.repeat(np.arange(self.num_strands, dtype=np.int64), self.counts)

    def roots(self) -> np.ndarray:
        """(N, 3) float32: the first point of every strand; InputError if a strand is empty."""
        if self.num_strands and self.counts.min() == 0:
            raise InputError(f"strand {int(np.argmin(self.counts))} has no points and so no root")
        return self.points[self.offsets[:-1]]

    def identical(self, other: Strands) -> bool:
        """True when both hold the same counts and bit-identical points, widths and colours."""
        def same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
            if a is None or b is None:
                return a is None and b is None
            return a.shape == b.shape and a.tobytes() == b.tobytes()
        return (np.array_equal(self.counts, other.counts) and same(self.points, other.points)
                and same(self.widths, other.widths) and same(self.colors, other.colors))


def _strand_of(counts: np.ndarray, point: int) -> int:
    """Index of the strand that holds flat point index ``point``."""
    return int(np.searchsorted(np.cumsum(counts), point, side="right"))


def _per_strand_colors(per_point: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Per-point colours (P, 3) → per-strand colours (N, 3) float32.

    Our model keeps one colour per strand: a strand whose points share a colour keeps it exactly;
    otherwise it gets the mean (lossy, by design). Empty strands get black.
    """
    n = len(counts)
    out = np.zeros((n, 3), np.float32)
    if len(per_point) == 0:
        return out
    idx = np.repeat(np.arange(n), counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    nonempty = counts > 0
    first = per_point[np.minimum(starts, len(per_point) - 1)]
    differs = ~np.all(per_point == first[idx], axis=1)
    varying = np.bincount(idx, weights=differs, minlength=n) > 0
    out[nonempty] = first[nonempty]
    if varying.any():
        sums = np.stack([np.bincount(idx, weights=per_point[:, k].astype(np.float64), minlength=n)
                         for k in range(3)], 1)
        out[varying] = (sums[varying] / counts[varying, None]).astype(np.float32)
    return out


def _read_bytes(path: Path) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None


def _build(path: Path, points: np.ndarray, counts: np.ndarray, widths: np.ndarray | None = None,
           colors: np.ndarray | None = None) -> Strands:
    """Strands from data read out of ``path``; the model's own checks become InputErrors naming it."""
    try:
        return Strands(points, counts, widths, colors)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------------------------
# Cem Yuksel .hair
# --------------------------------------------------------------------------------------------

HAIR_SEGMENTS, HAIR_POINTS, HAIR_THICKNESS, HAIR_TRANSPARENCY, HAIR_COLORS = 1, 2, 4, 8, 16
HAIR_UVS = 32  # LuxCore's extension (2 floats per point); read past, never written
_HAIR_HEADER = struct.Struct("<4sIIIIff3f88s")  # 128 bytes: signature … info, see §6.1
_HAIR_INFO_BYTES = 88


def write_hair(path: Path, strands: Strands, *, default_width: float = DEFAULT_STRAND_WIDTH,
               info: str | None = None) -> Path:
    """Write a Cem Yuksel ``.hair`` file (binary little-endian, 128-byte header).

    Arrays written: segments (omitted when every strand has the same length: the header's
    default then says it), points, thickness (= ``strands.widths``, full widths) when present,
    colours (per strand, repeated over its points) when present. The header's default thickness
    is ``default_width``, default colour white, default transparency 0. ``info`` (ASCII, at most
    87 bytes so that it stays NUL-terminated) defaults to a note on our frame and units.
    Strands need 1 to 65 536 points (segments are uint16); otherwise InputError.
    """
    path = Path(path)
    counts = strands.counts
    n, p = strands.num_strands, strands.num_points
    if n and counts.min() < 1:
        raise InputError(f"{path}: .hair strands need at least one point (strand "
                         f"{int(np.argmin(counts))} has none)")
    if n and counts.max() > 65536:
        raise InputError(f"{path}: .hair strands have at most 65536 points (strand "
                         f"{int(np.argmax(counts))} has {int(counts.max())})")
    if n > 0xFFFFFFFF or p > 0xFFFFFFFF:
        raise InputError(f"{path}: too many strands or points for .hair ({n}, {p})")
    if not (np.isfinite(default_width) and default_width >= 0):
        raise InputError(f"default strand width must be ≥ 0, got {default_width}")
    if info is None:
        info = f"panohair: {FRAME_NOTE} (1 = {PANOHEAD_METERS_PER_UNIT:g} m); thickness = diameter"
    info_bytes = info.encode("ascii", "replace")
    if len(info_bytes) >= _HAIR_INFO_BYTES:
        raise InputError(f"{path}: .hair info text is {len(info_bytes)} bytes, at most "
                         f"{_HAIR_INFO_BYTES - 1} fit")
    uniform = strands.uniform_length
    bits = HAIR_POINTS
    chunks: list[bytes] = []
    if uniform is None:
        bits |= HAIR_SEGMENTS
        chunks.append((counts - 1).astype("<u2").tobytes())
    chunks.append(strands.points.astype("<f4").tobytes())
    if strands.widths is not None:
        bits |= HAIR_THICKNESS
        chunks.append(strands.widths.astype("<f4").tobytes())
    if strands.colors is not None:
        bits |= HAIR_COLORS
        chunks.append(np.repeat(strands.colors, counts, axis=0).astype("<f4").tobytes())
    d_segments = max(uniform - 1, 0) if uniform is not None else 0
    header = _HAIR_HEADER.pack(b"HAIR", n, p, bits, d_segments, float(default_width), 0.0,
                               1.0, 1.0, 1.0, info_bytes)
    write_bytes(path, header + b"".join(chunks))
    return path


def read_hair(path: Path) -> Strands:
    """Read a ``.hair`` file: Cem Yuksel's layout, or MonoHair's headerless one (§6.2).

    Absent arrays take the header's defaults: segments (every strand d_segments + 1 points),
    thickness (widths all d_thickness), colours (all d_color). Per-point colours become one colour
    per strand (exact when a strand's points share it, else their mean); transparency and
    LuxCore's UVs are checked for size and dropped. MonoHair files carry no widths or colours.
    """
    path = Path(path)
    data = _read_bytes(path)
    if data[:4] != b"HAIR":
        mono = _read_monohair(data, path)
        if mono is None:
            raise InputError(f"{path}: not a .hair file (no 'HAIR' signature, and not MonoHair's "
                             "headerless layout)")
        return mono
    if len(data) < _HAIR_HEADER.size:
        raise InputError(f"{path}: truncated .hair header ({len(data)} of 128 bytes)")
    _, n, p, bits, d_seg, d_thick, _, r, g, b, _ = _HAIR_HEADER.unpack_from(data)
    if bits & ~0x3F:
        raise InputError(f"{path}: unknown .hair array bits {bits:#x}")
    if not bits & HAIR_POINTS:
        raise InputError(f"{path}: .hair file has no points array")
    # Sizes in Python integers (no overflow), all checked before anything is allocated.
    sizes = [(HAIR_SEGMENTS, 2 * n), (HAIR_POINTS, 12 * p), (HAIR_THICKNESS, 4 * p),
             (HAIR_TRANSPARENCY, 4 * p), (HAIR_COLORS, 12 * p), (HAIR_UVS, 8 * p)]
    expected = _HAIR_HEADER.size + sum(size for bit, size in sizes if bits & bit)
    if len(data) < expected:
        raise InputError(f"{path}: truncated .hair file ({len(data)} bytes, its header needs {expected})")
    if len(data) > expected:
        raise InputError(f"{path}: {len(data) - expected} unexpected bytes after the .hair arrays")
    off = _HAIR_HEADER.size
    if bits & HAIR_SEGMENTS:
        counts = np.frombuffer(data, "<u2", n, off).astype(np.int64) + 1
        off += 2 * n
        if int(counts.sum()) != p:
            raise InputError(f"{path}: .hair segments add up to {int(counts.sum())} points, the "
                             f"header says {p}")
    else:
        # Every strand has d_segments + 1 ≥ 1 points, so n ≤ p, which the size check bounds.
        if n * (d_seg + 1) != p:
            raise InputError(f"{path}: {n} strands of {d_seg + 1} points (header default) are not "
                             f"the header's {p} points")
        counts = np.full(n, d_seg + 1, np.int64)
    points = np.frombuffer(data, "<f4", 3 * p, off).reshape(p, 3).astype(np.float32)
    off += 12 * p
    if bits & HAIR_THICKNESS:
        widths = np.frombuffer(data, "<f4", p, off).astype(np.float32)
        off += 4 * p
    else:
        if p and not (np.isfinite(d_thick) and d_thick >= 0):
            raise InputError(f"{path}: bad default thickness {d_thick} in the .hair header")
        widths = np.full(p, d_thick, np.float32)
    if bits & HAIR_TRANSPARENCY:
        off += 4 * p  # our model has no transparency
    if bits & HAIR_COLORS:
        per_point = np.frombuffer(data, "<f4", 3 * p, off).reshape(p, 3).astype(np.float32)
        if not np.isfinite(per_point).all():
            raise InputError(f"{path}: non-finite .hair colours")
        colors = _per_strand_colors(per_point, counts)
    else:
        colors = np.tile(np.array([r, g, b], np.float32), (n, 1))
    return _build(path, points, counts, widths, colors)


def _read_monohair(data: bytes, path: Path) -> Strands | None:
    """MonoHair's layout (uint32 N, uint32 P, uint16 × N points per strand, float32 × 3P), or None.

    Recognised only when the file size and the counts agree exactly, as §6.2 prescribes. Byte
    order is the writer's native one; we assume little-endian (every machine MonoHair runs on).
    """
    if len(data) < 8:
        return None
    n, p = struct.unpack_from("<II", data)
    if len(data) != 8 + 2 * n + 12 * p:
        return None
    counts = np.frombuffer(data, "<u2", n, 8).astype(np.int64)
    if int(counts.sum()) != p:
        return None
    points = np.frombuffer(data, "<f4", 3 * p, 8 + 2 * n).reshape(p, 3).astype(np.float32)
    return _build(path, points, counts)


# --------------------------------------------------------------------------------------------
# USC-HairSalon .data
# --------------------------------------------------------------------------------------------


def write_usc_data(path: Path, strands: Strands) -> Path:
    """Write a USC-HairSalon ``.data`` file: int32 N, then per strand int32 n_i and float32 × 3n_i.

    Points are written as they are, in our world frame: USC-HairSalon's own frame is not part of
    the format (no header), so no conversion is applied; transform the points first if a consumer
    expects another frame. Widths and colours are not stored.
    """
    path = Path(path)
    n, p = strands.num_strands, strands.num_points
    if n > _INT32_MAX or (n and strands.counts.max() > _INT32_MAX):
        raise InputError(f"{path}: too many strands or points for .data")
    # One int32/float32 word stream: counts at their positions, coordinates everywhere else.
    words = np.empty(1 + n + 3 * p, "<i4")
    words[0] = n
    count_pos = 1 + np.arange(n, dtype=np.int64) + 3 * strands.offsets[:-1]
    words[count_pos] = strands.counts
    is_coord = np.ones(len(words), bool)
    is_coord[0] = False
    is_coord[count_pos] = False
    words.view("<f4")[is_coord] = strands.points.reshape(-1)
    write_bytes(path, words.tobytes())
    return path


def read_usc_data(path: Path) -> Strands:
    """Read a USC-HairSalon ``.data`` file (strands of any lengths, 0 and 1 point included).

    Points are returned as stored (no frame conversion, see :func:`write_usc_data`); widths and
    colours are None.
    """
    path = Path(path)
    data = _read_bytes(path)
    if len(data) < 4:
        raise InputError(f"{path}: truncated .data file ({len(data)} bytes, no strand count)")
    if len(data) % 4:
        raise InputError(f"{path}: .data size {len(data)} is not a multiple of 4 bytes "
                         "(truncated, or not a .data file)")
    words = np.frombuffer(data, "<i4")
    total = len(words)
    n = int(words[0])
    if n < 0:
        raise InputError(f"{path}: negative strand count {n}")
    if n > total - 1:  # every strand takes at least its count word: bounds n by the file size
        raise InputError(f"{path}: .data file claims {n} strands but holds at most {total - 1}")
    count_pos = None
    if n:
        # Fast path, the common case: all strands have the first strand's length.
        length = int(words[1])
        if length >= 0 and 1 + n * (1 + 3 * length) == total:
            pos = 1 + np.arange(n, dtype=np.int64) * (1 + 3 * length)
            if bool((words[pos] == length).all()):
                count_pos = pos
    if count_pos is None:
        count_pos = np.empty(n, np.int64)
        pos = 1
        for i in range(n):
            if pos >= total:
                raise InputError(f"{path}: truncated .data file (strand {i} of {n} missing)")
            k = int(words[pos])
            if k < 0:
                raise InputError(f"{path}: strand {i} has a negative point count {k}")
            if pos + 1 + 3 * k > total:
                raise InputError(f"{path}: truncated .data file (strand {i} claims {k} points)")
            count_pos[i] = pos
            pos += 1 + 3 * k
        if pos != total:
            raise InputError(f"{path}: {4 * (total - pos)} unexpected bytes after the last strand")
    counts = words[count_pos].astype(np.int64)
    is_coord = np.ones(total, bool)
    is_coord[0] = False
    is_coord[count_pos] = False
    points = words.view("<f4")[is_coord].astype(np.float32).reshape(-1, 3)
    return _build(path, points, counts)


# --------------------------------------------------------------------------------------------
# USD BasisCurves
# --------------------------------------------------------------------------------------------

USD_ROOT_PRIM = "/Hair"
"""The default prim: an Xform of kind ``component``."""
USD_CURVES_PRIM = "/Hair/Strands"
"""The BasisCurves prim holding every strand."""

CurveType = Literal["linear", "catmullRom"]


def _tf_message(exc: BaseException) -> str:
    """The human part of a pxr Tf error ("Error in '…' at line … : 'message'")."""
    found = re.findall(r" : '(.*?)'\s*$", str(exc).strip(), flags=re.DOTALL)
    return " ".join((found[-1] if found else str(exc)).split())[:300]


def write_usd(path: Path, strands: Strands, *, curve_type: CurveType = "linear",
              meters_per_unit: float = PANOHEAD_METERS_PER_UNIT,
              default_width: float = DEFAULT_STRAND_WIDTH) -> Path:
    """Write strands as one USD BasisCurves prim; ``.usda`` (text) or ``.usdc``/``.usd`` (crate).

    Layout: default prim ``/Hair`` (Xform, kind component) holding ``/Hair/Strands``
    (BasisCurves) with ``curveVertexCounts``, ``points``, ``widths`` (full widths: per point,
    interpolation ``vertex``, or ``default_width`` with interpolation ``constant`` when the
    strands have none), ``extent`` and, when present, ``primvars:displayColor`` (``uniform``: one
    per strand). Stage metadata: ``upAxis`` Y, ``metersPerUnit`` (default
    :data:`PANOHEAD_METERS_PER_UNIT`). ``curve_type`` "linear" (the default, exact polylines) or
    "catmullRom" (cubic, basis catmullRom, wrap pinned: a smooth curve through every point, ends
    included). Every strand needs at least 2 points. The file is exported to a temporary file
    with the same extension and renamed into place.
    """
    from pxr import Kind, Tf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise InputError(f"{path}: USD files end in .usda, .usdc or .usd")
    if curve_type not in ("linear", "catmullRom"):
        raise InputError(f"unknown USD curve type {curve_type!r}; use 'linear' or 'catmullRom'")
    if not (np.isfinite(meters_per_unit) and meters_per_unit > 0):
        raise InputError(f"metersPerUnit must be positive, got {meters_per_unit}")
    if not (np.isfinite(default_width) and default_width >= 0):
        raise InputError(f"default strand width must be ≥ 0, got {default_width}")
    counts = strands.counts
    if strands.num_strands and counts.min() < 2:
        i = int(np.argmin(counts))
        raise InputError(f"{path}: USD curves need at least 2 points (strand {i} has {int(counts[i])})")
    if strands.num_points > _INT32_MAX:
        raise InputError(f"{path}: too many points for USD int counts ({strands.num_points})")

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    stage.GetRootLayer().documentation = (
        f"panohair strands: {strands.num_strands} strands, {strands.num_points} points; "
        f"{FRAME_NOTE}; widths are full widths (diameters)")
    root = UsdGeom.Xform.Define(stage, USD_ROOT_PRIM)
    stage.SetDefaultPrim(root.GetPrim())
    Usd.ModelAPI(root.GetPrim()).SetKind(Kind.Tokens.component)
    curves = UsdGeom.BasisCurves.Define(stage, USD_CURVES_PRIM)
    if curve_type == "linear":
        curves.CreateTypeAttr(UsdGeom.Tokens.linear)
    else:
        curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
        curves.CreateBasisAttr(UsdGeom.Tokens.catmullRom)
        curves.CreateWrapAttr(UsdGeom.Tokens.pinned)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(strands.points))
    if strands.widths is not None:
        curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(strands.widths))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        half = float(strands.widths.max(initial=0.0)) / 2
    else:
        curves.CreateWidthsAttr(Vt.FloatArray([float(default_width)]))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
        half = float(default_width) / 2
    if strands.num_points:
        # Conservative bounds: points ± the largest half width (a catmullRom curve stays within
        # its control points' hull only approximately, so the cubic case gets the same bounds).
        lo = strands.points.min(axis=0).astype(np.float64) - half
        hi = strands.points.max(axis=0).astype(np.float64) + half
        curves.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi]).astype(np.float32)))
    if strands.colors is not None:
        curves.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform).Set(
            Vt.Vec3fArray.FromNumpy(strands.colors))
    with atomic_path(path) as tmp:
        try:
            ok = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException as exc:
            raise InputError(f"cannot write {path}: {_tf_message(exc)}") from None
        if not ok:
            raise InputError(f"cannot write {path}")
    return path


def read_usd(path: Path, *, convert_frame: bool = False) -> Strands:
    """Read every BasisCurves prim under the default prim (or the whole stage) into one Strands.

    Points are taken at the earliest time (the default value if not animated) and moved into
    stage space by their prims' transforms (identity for our files, left bit-exact). Widths of
    any interpolation (vertex, varying when it means one per point, uniform, constant) become
    per-point widths; ``primvars:displayColor`` becomes per-strand colours. Cubic curves are read
    as their control points. With ``convert_frame`` a Z-up stage is rotated to Y up ((x, y, z) →
    (x, z, −y), −90° about x) and points and widths are rescaled from the stage's
    ``metersPerUnit`` to PanoHead units (:data:`PANOHEAD_METERS_PER_UNIT`); by default the
    stage's own frame and units are kept.
    """
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom

    path = Path(path)
    if not path.is_file():
        raise InputError(f"cannot read {path}: no such file")
    try:
        # Anonymous: a fresh read every time, never a stale layer from the registry's cache.
        layer = Sdf.Layer.OpenAsAnonymous(str(path))
        stage = Usd.Stage.Open(layer) if layer is not None else None
    except Tf.ErrorException as exc:
        raise InputError(f"{path}: not a readable USD file ({_tf_message(exc)})") from None
    if stage is None:
        raise InputError(f"{path}: not a readable USD file")
    start = stage.GetDefaultPrim() or stage.GetPseudoRoot()
    prims = [p for p in Usd.PrimRange(start) if p.IsA(UsdGeom.BasisCurves)]
    if not prims:
        raise InputError(f"{path}: no BasisCurves prim in the USD file")
    time = Usd.TimeCode.EarliestTime()
    all_pts, all_counts, all_widths, all_colors = [], [], [], []
    for prim in prims:
        curves = UsdGeom.BasisCurves(prim)
        where = f"{path}: {prim.GetPath()}"
        counts_value = curves.GetCurveVertexCountsAttr().Get(time)
        counts = np.asarray(counts_value if counts_value is not None else [], np.int64).reshape(-1)
        pts_value = curves.GetPointsAttr().Get(time)
        # np.array copies: the result must not alias (read-only) memory owned by pxr.
        pts = np.array(pts_value if pts_value is not None else [], np.float32).reshape(-1, 3)
        if counts.size and counts.min() < 0:
            raise InputError(f"{where}: negative curveVertexCounts")
        if int(counts.sum()) != len(pts):
            raise InputError(f"{where}: curveVertexCounts add up to {int(counts.sum())}, "
                             f"not the {len(pts)} points")
        xf = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)
        if xf != Gf.Matrix4d(1.0) and len(pts):
            m = np.array(xf, np.float64)  # row-vector convention: p' = [p, 1] · M
            pts = (pts.astype(np.float64) @ m[:3, :3] + m[3, :3]).astype(np.float32)
        all_pts.append(pts)
        all_counts.append(counts)
        all_widths.append(_usd_widths(curves, counts, time, where))
        all_colors.append(_usd_colors(curves, counts, time, where))
    counts = np.concatenate(all_counts)
    pts = np.concatenate(all_pts)
    widths = None if any(w is None for w in all_widths) else np.concatenate(all_widths)
    colors = None if any(c is None for c in all_colors) else np.concatenate(all_colors)
    if convert_frame:
        if UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z:
            pts = np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], 1)
        scale = UsdGeom.GetStageMetersPerUnit(stage) / PANOHEAD_METERS_PER_UNIT
        pts = (pts.astype(np.float64) * scale).astype(np.float32)
        if widths is not None:
            widths = (widths.astype(np.float64) * scale).astype(np.float32)
    return _build(path, pts, counts, widths, colors)


def _expand_by_interpolation(values: np.ndarray, interp: str, counts: np.ndarray, what: str,
                             where: str) -> np.ndarray:
    """Primvar values (k, …) of a given interpolation → one row per point (P, …)."""
    p = int(counts.sum())
    if interp == "constant" and len(values) == 1:
        return np.repeat(values, p, axis=0)
    if interp == "uniform" and len(values) == len(counts):
        return np.repeat(values, counts, axis=0)
    if interp in ("vertex", "varying", "faceVarying") and len(values) == p:
        return values
    raise InputError(f"{where}: {len(values)} {what} do not fit interpolation {interp!r} "
                     f"for {len(counts)} curves of {p} points")


def _usd_widths(curves: Any, counts: np.ndarray, time: Any, where: str) -> np.ndarray | None:
    value = curves.GetWidthsAttr().Get(time)
    if value is None or len(value) == 0:
        return None
    w = np.array(value, np.float32).reshape(-1)
    return _expand_by_interpolation(w, str(curves.GetWidthsInterpolation()), counts, "widths", where)


def _usd_colors(curves: Any, counts: np.ndarray, time: Any, where: str) -> np.ndarray | None:
    from pxr import UsdGeom

    primvar = UsdGeom.PrimvarsAPI(curves.GetPrim()).GetPrimvar("displayColor")
    if not primvar or not primvar.HasValue():
        return None
    value = primvar.ComputeFlattened(time)  # resolves indexed primvars
    if value is None or len(value) == 0:
        return None
    c = np.array(value, np.float32).reshape(-1, 3)
    interp = str(primvar.GetInterpolation())
    if interp == "uniform" and len(c) == len(counts):
        return c
    if interp == "constant" and len(c) == 1:
        return np.repeat(c, len(counts), axis=0)
    per_point = _expand_by_interpolation(c, interp, counts, "displayColor values", where)
    if not np.isfinite(per_point).all():
        raise InputError(f"{where}: non-finite displayColor")
    return _per_strand_colors(per_point, counts)


# --------------------------------------------------------------------------------------------
# PLY polylines
# --------------------------------------------------------------------------------------------


def write_ply_strands(path: Path, strands: Strands, *, comment: str = "") -> Path:
    """Write strands as a binary little-endian PLY polyline file.

    ``element vertex`` with float x, y, z, float width (when the strands have widths) and int
    strand_id; ``element edge`` with int vertex1, vertex2 joining consecutive points of a strand
    (0-based). Header comments give the frame, the strand and point counts and, for equal-length
    strands, ``points_per_strand L`` (for point-only consumers, see §6.5). Colours are not
    stored. Every strand needs at least one point (an empty one leaves no trace in the file).
    """
    path = Path(path)
    n, p = strands.num_strands, strands.num_points
    if n and strands.counts.min() < 1:
        raise InputError(f"{path}: PLY polylines cannot hold strand {int(np.argmin(strands.counts))}"
                         ", which has no points")
    if p > _INT32_MAX:
        raise InputError(f"{path}: too many points for PLY int indices ({p})")
    sid = strands.strand_index()
    first = np.flatnonzero(sid[:-1] == sid[1:])  # an edge wherever the next point is the same strand
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if strands.widths is not None:
        fields.append(("width", "<f4"))
    fields.append(("strand_id", "<i4"))
    vrec = np.empty(p, fields)
    vrec["x"], vrec["y"], vrec["z"] = strands.points.T
    if strands.widths is not None:
        vrec["width"] = strands.widths
    vrec["strand_id"] = sid
    erec = np.empty(len(first), [("vertex1", "<i4"), ("vertex2", "<i4")])
    erec["vertex1"] = first
    erec["vertex2"] = first + 1
    notes = [f"panohair strands: {FRAME_NOTE}; width = full width (diameter)",
             f"strands {n} points {p}"]
    if strands.uniform_length is not None and n:
        notes.append(f"points_per_strand {strands.uniform_length}")
    header = ply_header([
        ("vertex", p, [f"{'int' if t == '<i4' else 'float'} {name}" for name, t in fields]),
        ("edge", len(erec), ["int vertex1", "int vertex2"]),
    ], "\n".join(notes + comment.splitlines()))
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        f.write(vrec.tobytes())
        f.write(erec.tobytes())
    return path


def read_ply_strands(path: Path, *, points_per_strand: int | None = None) -> Strands:
    """Read PLY polylines: strands from the ``edge`` element, else from ``strand_id``, else L.

    Edges must join consecutive vertices (i, i + 1) in either direction, which any file storing
    strands contiguously satisfies; each maximal run of joined vertices is a strand (a lone vertex
    is a one-point strand). Without edges, a per-vertex ``strand_id`` property (runs of equal ids)
    or ``points_per_strand`` (point-only files such as NeuralHaircut's, L = 100) gives the
    structure. When both edges and strand ids are present they must agree. A ``width`` vertex
    property becomes the widths; other scalar properties and elements are skipped (elements with
    list properties, such as faces, are rejected: their size cannot be checked up front).
    """
    path = Path(path)
    data = _read_bytes(path)
    elements, start = parse_ply_header(data, path)
    records: dict[str, np.ndarray] = {}
    pos = start
    for el in elements:
        dt = ply_record_dtype(el, path)
        if dt.itemsize == 0 and el.count:
            raise InputError(f"{path}: PLY element {el.name[:60]!r} has no properties")
        size = el.count * dt.itemsize  # Python ints: checked against the file before reading
        if pos + size > len(data):
            raise InputError(f"{path}: truncated PLY file (element {el.name[:60]!r} needs {size} bytes, "
                             f"{len(data) - pos} left)")
        if el.name in records:
            raise InputError(f"{path}: repeated PLY element {el.name[:60]!r}")
        records[el.name] = np.frombuffer(data, dt, el.count, pos)
        pos += size
    if pos != len(data):
        raise InputError(f"{path}: {len(data) - pos} unexpected bytes after the PLY elements")
    vert = records.get("vertex")
    if vert is None or not {"x", "y", "z"} <= set(vert.dtype.names or ()):
        raise InputError(f"{path}: no vertex element with x, y, z")
    v = len(vert)
    points = np.stack([vert["x"], vert["y"], vert["z"]], -1).astype(np.float32)
    widths = vert["width"].astype(np.float32) if "width" in vert.dtype.names else None
    ids = None
    if "strand_id" in vert.dtype.names:
        raw = vert["strand_id"]
        if not np.issubdtype(raw.dtype, np.integer):
            raise InputError(f"{path}: strand_id must be an integer property")
        ids = raw.astype(np.int64)
    if "edge" in records:
        counts = _counts_from_edges(records["edge"], v, path)
        if ids is not None and not np.array_equal(counts, _counts_from_ids(ids, path)):
            raise InputError(f"{path}: PLY edges and strand_id disagree on the strands")
    elif ids is not None:
        counts = _counts_from_ids(ids, path)
    elif points_per_strand is not None:
        if points_per_strand < 1 or v % points_per_strand:
            raise InputError(f"{path}: {v} points are not strands of {points_per_strand} points")
        counts = np.full(v // points_per_strand, points_per_strand, np.int64)
    else:
        raise InputError(f"{path}: PLY has no edge element or strand_id: strand structure unknown "
                         "(give points_per_strand)")
    return _build(path, points, counts, widths)


def _counts_from_edges(edges: np.ndarray, v: int, path: Path) -> np.ndarray:
    """Strand lengths (N,) from edges that each join vertices i and i + 1."""
    names = set(edges.dtype.names or ())
    if not {"vertex1", "vertex2"} <= names:
        raise InputError(f"{path}: PLY edge element needs vertex1 and vertex2")
    a, b = edges["vertex1"], edges["vertex2"]
    if not (np.issubdtype(a.dtype, np.integer) and np.issubdtype(b.dtype, np.integer)):
        raise InputError(f"{path}: PLY edge indices must be integers")
    a, b = a.astype(np.int64), b.astype(np.int64)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    if len(lo) and (lo.min() < 0 or hi.max() >= v):
        raise InputError(f"{path}: PLY edge indices out of range 0..{v - 1}")
    if len(lo) and (hi - lo != 1).any():
        raise InputError(f"{path}: PLY edges must join consecutive vertices (i, i + 1); "
                         "other polyline layouts are not supported")
    joined = np.zeros(max(v - 1, 0), bool)
    joined[lo] = True
    if int(joined.sum()) != len(lo):
        raise InputError(f"{path}: repeated PLY edges")
    if v == 0:
        return np.zeros(0, np.int64)
    starts = np.concatenate([[0], np.flatnonzero(~joined) + 1, [v]])
    return np.diff(starts).astype(np.int64)


def _counts_from_ids(ids: np.ndarray, path: Path) -> np.ndarray:
    """Strand lengths from per-vertex strand ids that form contiguous runs."""
    if len(ids) == 0:
        return np.zeros(0, np.int64)
    if (np.diff(ids) < 0).any():
        raise InputError(f"{path}: strand_id values must not decrease (strands stored contiguously)")
    starts = np.concatenate([[0], np.flatnonzero(np.diff(ids) != 0) + 1, [len(ids)]])
    return np.diff(starts).astype(np.int64)


# --------------------------------------------------------------------------------------------
# Dispatch by extension
# --------------------------------------------------------------------------------------------

_WRITERS: dict[str, Callable[..., Path]] = {
    ".hair": write_hair, ".data": write_usc_data, ".usda": write_usd, ".usdc": write_usd,
    ".usd": write_usd, ".ply": write_ply_strands,
}
_READERS: dict[str, Callable[..., Strands]] = {
    ".hair": read_hair, ".data": read_usc_data, ".usda": read_usd, ".usdc": read_usd,
    ".usd": read_usd, ".ply": read_ply_strands,
}
STRAND_SUFFIXES = (".hair", ".data", ".usda", ".usdc", ".usd", ".ply")
"""File extensions :func:`write_strands` and :func:`read_strands` understand."""


def _pick(table: dict[str, Callable[..., Any]], path: Path) -> Callable[..., Any]:
    suffix = Path(path).suffix.lower()
    if suffix not in table:
        raise InputError(f"{path}: unknown strand file extension {suffix or '(none)'!r}; use one of "
                         + ", ".join(STRAND_SUFFIXES))
    return table[suffix]


def write_strands(path: Path, strands: Strands, **options: Any) -> Path:
    """Write ``strands`` in the format named by the extension; ``options`` go to that writer."""
    return _pick(_WRITERS, path)(Path(path), strands, **options)


def read_strands(path: Path, **options: Any) -> Strands:
    """Read strands from a file in the format named by its extension (see STRAND_SUFFIXES)."""
    return _pick(_READERS, path)(Path(path), **options)
