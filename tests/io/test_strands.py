"""Strand file formats: the Strands model, bit-exact round trips, layouts, malformed files, fuzzing.

The USD checks run every validator registered with usd-core's UsdValidation framework, the one
``usdchecker`` uses in usd-core 26 (the wheel ships no ``usdchecker`` script and no Python
ComplianceChecker).
"""

from __future__ import annotations

import re
import struct
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from panohair.errors import InputError
from panohair.io.meshes import read_ply, write_ply
from panohair.io.strands import (
    DEFAULT_STRAND_WIDTH,
    HAIR_COLORS,
    HAIR_POINTS,
    HAIR_SEGMENTS,
    HAIR_THICKNESS,
    HAIR_TRANSPARENCY,
    HAIR_UVS,
    PANOHEAD_METERS_PER_UNIT,
    STRAND_SUFFIXES,
    Strands,
    read_hair,
    read_ply_strands,
    read_strands,
    read_usc_data,
    read_usd,
    write_hair,
    write_ply_strands,
    write_strands,
    write_usc_data,
    write_usd,
)

FORMATS = (".hair", ".data", ".usda", ".usdc", ".ply")


def _strands(counts, seed: int = 0, widths: bool = True, colors: bool = True) -> Strands:
    rng = np.random.default_rng(seed)
    counts = np.asarray(counts, np.int64)
    p = int(counts.sum())
    return Strands(rng.normal(size=(p, 3)).astype(np.float32), counts,
                   rng.random(p).astype(np.float32) * 1e-3 if widths else None,
                   rng.random((len(counts), 3)).astype(np.float32) if colors else None)


def _expected(s: Strands, suffix: str) -> Strands:
    """What a round trip through ``suffix`` keeps: each format's documented fields and defaults."""
    widths, colors = s.widths, s.colors
    if suffix == ".data":
        widths = colors = None
    elif suffix == ".ply":
        colors = None
    elif suffix == ".hair":  # the header defaults fill what the arrays do not carry
        if widths is None:
            widths = np.full(s.num_points, DEFAULT_STRAND_WIDTH, np.float32)
        if colors is None:
            colors = np.ones((s.num_strands, 3), np.float32)
    elif suffix in (".usda", ".usdc") and widths is None:
        widths = np.full(s.num_points, DEFAULT_STRAND_WIDTH, np.float32)
    return Strands(s.points, s.counts, widths, colors)


def _usd_problems(path: Path) -> list[str]:
    """Errors and warnings of every registered UsdValidation validator (what usdchecker runs)."""
    from pxr import Usd, UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


def _one_line_error(excinfo, path: Path, fragment: str) -> None:
    msg = str(excinfo.value)
    assert "\n" not in msg and str(path) in msg and fragment in msg, msg


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------


def test_strands_from_array_and_flat_forms_agree():
    pts = np.arange(2 * 4 * 3, dtype=np.float32).reshape(2, 4, 3)
    a = Strands.from_array(pts, widths=np.ones((2, 4)), colors=np.zeros((2, 3)))
    b = Strands(pts)  # (N, L, 3) accepted directly
    c = Strands(pts.reshape(8, 3), [4, 4], np.ones(8), np.zeros((2, 3)))
    assert a.points.shape == (8, 3) and a.counts.dtype == np.int64 and a.widths.dtype == np.float32
    assert a.identical(c) and b.points.tobytes() == a.points.tobytes()
    assert a.uniform_length == 4 and a.as_array().shape == (2, 4, 3)
    assert np.array_equal(a.as_array(), pts)
    assert [x.shape for x in a.split()] == [(4, 3), (4, 3)]
    assert np.array_equal(a.roots(), pts[:, 0])


def test_strands_of_varying_lengths_split_and_rebuild():
    s = _strands([3, 0, 1, 5])
    parts = s.split()
    assert [len(x) for x in parts] == [3, 0, 1, 5]
    assert np.array_equal(s.offsets, [0, 3, 3, 4, 9]) and s.uniform_length is None
    assert np.array_equal(s.strand_index(), [0, 0, 0, 2, 3, 3, 3, 3, 3])
    rebuilt = Strands.from_list(parts, widths=np.split(s.widths, s.offsets[1:-1]), colors=s.colors)
    assert rebuilt.identical(s)
    with pytest.raises(InputError, match="different point counts"):
        s.as_array()
    with pytest.raises(InputError, match="no points"):
        s.roots()
    empty = Strands.from_list([])
    assert empty.num_strands == 0 and empty.num_points == 0 and empty.split() == []


@pytest.mark.parametrize("kwargs, fragment", [
    ({"points": np.zeros((4, 3)), "counts": None}, "need counts"),
    ({"points": np.zeros((4, 2)), "counts": [4]}, "must be (P, 3)"),
    ({"points": np.zeros((4, 3)), "counts": [2, 1]}, "add up to 3"),
    ({"points": np.zeros((4, 3)), "counts": [5, -1]}, "negative point count"),
    ({"points": np.zeros((4, 3)), "counts": [2.0, 2.0]}, "integer"),
    ({"points": np.array([[0, 0, 0], [np.nan, 0, 0]]), "counts": [1, 1]}, "strand 1 has a non-finite"),
    ({"points": np.zeros((2, 3)), "counts": [2], "widths": np.ones(3)}, "widths must have shape"),
    ({"points": np.zeros((2, 3)), "counts": [2], "widths": [1.0, -1.0]}, "negative or non-finite width"),
    ({"points": np.zeros((2, 3)), "counts": [1, 1], "colors": np.zeros((1, 3))}, "colors must have shape"),
    ({"points": np.zeros((2, 3)), "counts": [1, 1], "colors": np.full((2, 3), np.inf)}, "finite"),
])
def test_strands_reject_inconsistent_input(kwargs, fragment):
    with pytest.raises(InputError, match=re.escape(fragment)):
        Strands(**kwargs)


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------

ROUND_TRIP_CASES = {
    "uniform": {"counts": [7] * 6},
    "varying": {"counts": [2, 9, 3, 17, 2, 5]},
    "no widths or colours": {"counts": [4, 6, 2], "widths": False, "colors": False},
}


@pytest.mark.parametrize("suffix", FORMATS)
@pytest.mark.parametrize("case", list(ROUND_TRIP_CASES))
def test_round_trip_is_bit_exact(tmp_path, suffix, case):
    s = _strands(**ROUND_TRIP_CASES[case])
    # Values that text formats get wrong unless they print shortest round-trip digits.
    s.points[0] = [np.float32(0.1), np.float32(1) / np.float32(3), np.float32(-0.0)]
    s.points[1] = [np.finfo(np.float32).tiny, np.float32(1e-45), np.finfo(np.float32).max]
    path = tmp_path / f"strands{suffix}"
    assert write_strands(path, s) == path
    back = read_strands(path)
    assert back.identical(_expected(s, suffix))
    assert back.points.flags.writeable and (back.widths is None or back.widths.flags.writeable)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


@pytest.mark.parametrize("suffix", [".hair", ".data", ".ply"])
def test_one_point_strands_round_trip(tmp_path, suffix):
    s = _strands([1, 3, 1, 1], colors=False)
    write_strands(tmp_path / f"s{suffix}", s)
    assert read_strands(tmp_path / f"s{suffix}").identical(_expected(s, suffix))


@pytest.mark.parametrize("suffix", FORMATS)
def test_no_strands_round_trip(tmp_path, suffix):
    s = Strands(np.zeros((0, 3), np.float32), np.zeros(0, np.int64))
    write_strands(tmp_path / f"s{suffix}", s)
    back = read_strands(tmp_path / f"s{suffix}")
    assert back.num_strands == 0 and back.num_points == 0


def test_usc_data_keeps_empty_strands(tmp_path):
    s = _strands([0, 3, 0, 1, 0], widths=False, colors=False)
    write_usc_data(tmp_path / "s.data", s)
    assert read_usc_data(tmp_path / "s.data").identical(s)


@pytest.mark.parametrize("suffix, fragment", [
    (".hair", "at least one point"), (".usda", "at least 2 points"), (".ply", "no points")])
def test_writers_reject_strands_their_format_cannot_hold(tmp_path, suffix, fragment):
    counts = [3, 0, 2] if suffix != ".usda" else [3, 1, 2]
    with pytest.raises(InputError, match=fragment):
        write_strands(tmp_path / f"s{suffix}", _strands(counts))
    assert not list(tmp_path.iterdir())


def test_hair_writer_rejects_strands_longer_than_uint16_segments(tmp_path):
    s = Strands(np.zeros((65537 + 2, 3), np.float32), [65537, 2])
    with pytest.raises(InputError, match="at most 65536 points"):
        write_hair(tmp_path / "s.hair", s)
    write_hair(tmp_path / "ok.hair", Strands(np.zeros((65536 + 2, 3), np.float32), [65536, 2]))
    assert np.array_equal(read_hair(tmp_path / "ok.hair").counts, [65536, 2])


def test_dispatch_rejects_unknown_extensions_and_missing_files(tmp_path):
    s = _strands([2, 2])
    for name in ("s.obj", "s"):
        with pytest.raises(InputError, match="unknown strand file extension") as exc:
            write_strands(tmp_path / name, s)
        _one_line_error(exc, tmp_path / name, ".hair, .data, .usda, .usdc")
        with pytest.raises(InputError, match="unknown strand file extension"):
            read_strands(tmp_path / name)
    for suffix in STRAND_SUFFIXES:
        with pytest.raises(InputError, match="cannot read") as exc:
            read_strands(tmp_path / f"missing{suffix}")
        _one_line_error(exc, tmp_path / f"missing{suffix}", "cannot read")
    write_strands(tmp_path / "UPPER.HAIR", s)  # extensions are matched case-insensitively
    assert read_strands(tmp_path / "UPPER.HAIR").points.tobytes() == s.points.tobytes()


def test_a_failed_write_leaves_the_old_file_alone(tmp_path):
    path = tmp_path / "s.hair"
    write_hair(path, _strands([2, 2]))
    before = path.read_bytes()
    with pytest.raises(InputError):
        write_hair(path, _strands([2, 0]))
    with pytest.raises(InputError):
        write_hair(path, _strands([2, 2]), info="x" * 200)
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["s.hair"]


# --------------------------------------------------------------------------------------------
# Cem Yuksel .hair
# --------------------------------------------------------------------------------------------

_HDR = struct.Struct("<4sIIIIff3f88s")


def _hair_bytes(n, p, bits, arrays, d_seg=0, d_thick=1.0, d_transp=0.0, d_color=(1.0, 1.0, 1.0),
                info=b"") -> bytes:
    return _HDR.pack(b"HAIR", n, p, bits, d_seg, d_thick, d_transp, *d_color, info) + b"".join(
        np.asarray(a).tobytes() for a in arrays)


def test_hair_header_layout(tmp_path):
    s = _strands([2, 3, 4])
    write_hair(tmp_path / "s.hair", s)
    data = (tmp_path / "s.hair").read_bytes()
    sig, n, p, bits, d_seg, d_thick, d_transp, r, g, b, info = _HDR.unpack_from(data)
    assert _HDR.size == 128 and sig == b"HAIR" and (n, p) == (3, 9)
    assert bits == HAIR_SEGMENTS | HAIR_POINTS | HAIR_THICKNESS | HAIR_COLORS
    assert np.array_equal(np.frombuffer(data, "<u2", 3, 128), [1, 2, 3])  # segments = points − 1
    assert np.frombuffer(data, "<f4", 27, 134).tobytes() == s.points.tobytes()
    assert d_thick == np.float32(DEFAULT_STRAND_WIDTH) and d_transp == 0 and (r, g, b) == (1, 1, 1)
    text = info.rstrip(b"\0").decode()
    assert "y up" in text and f"{PANOHEAD_METERS_PER_UNIT:g} m" in text and info.endswith(b"\0")
    assert len(data) == 128 + 2 * 3 + 12 * 9 + 4 * 9 + 12 * 9
    # Equal lengths: no segments array, the header default says it.
    write_hair(tmp_path / "u.hair", _strands([5] * 4, widths=False, colors=False))
    data = (tmp_path / "u.hair").read_bytes()
    _, n, p, bits, d_seg, *_ = _HDR.unpack_from(data)
    assert (n, p, bits, d_seg) == (4, 20, HAIR_POINTS, 4) and len(data) == 128 + 12 * 20


def test_hair_reader_honours_header_defaults(tmp_path):
    pts = np.arange(18, dtype="<f4").reshape(6, 3)
    path = tmp_path / "d.hair"
    path.write_bytes(_hair_bytes(2, 6, HAIR_POINTS, [pts], d_seg=2, d_thick=0.25, d_color=(0.5, 0.25, 1)))
    s = read_hair(path)
    assert np.array_equal(s.counts, [3, 3]) and s.points.tobytes() == pts.tobytes()
    assert np.array_equal(s.widths, np.full(6, 0.25, np.float32))
    assert np.array_equal(s.colors, [[0.5, 0.25, 1], [0.5, 0.25, 1]])


def test_hair_reader_skips_transparency_and_uvs_and_averages_varying_colours(tmp_path):
    pts = np.arange(15, dtype="<f4").reshape(5, 3)
    seg = np.array([1, 2], "<u2")
    thick = np.linspace(0.1, 0.5, 5).astype("<f4")
    transp = np.full(5, 0.5, "<f4")
    colors = np.array([[1, 0, 0], [1, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0.5, 1]], "<f4")
    uvs = np.zeros((5, 2), "<f4")
    bits = HAIR_SEGMENTS | HAIR_POINTS | HAIR_THICKNESS | HAIR_TRANSPARENCY | HAIR_COLORS | HAIR_UVS
    path = tmp_path / "full.hair"
    path.write_bytes(_hair_bytes(2, 5, bits, [seg, pts, thick, transp, colors, uvs]))
    s = read_hair(path)
    assert np.array_equal(s.counts, [2, 3]) and s.widths.tobytes() == thick.tobytes()
    assert np.array_equal(s.colors[0], [1, 0, 0])  # shared by the strand's points: exact
    np.testing.assert_allclose(s.colors[1], [0, 0.5, 1 / 3], rtol=1e-6)  # varying: the mean


def test_hair_reader_reads_monohair_layout(tmp_path):
    counts = np.array([3, 0, 2], "<u2")
    pts = np.random.default_rng(1).normal(size=(5, 3)).astype("<f4")
    path = tmp_path / "mono.hair"
    path.write_bytes(struct.pack("<II", 3, 5) + counts.tobytes() + pts.tobytes())
    s = read_hair(path)
    assert np.array_equal(s.counts, [3, 0, 2]) and s.points.tobytes() == pts.tobytes()
    assert s.widths is None and s.colors is None


def _valid_hair() -> bytes:
    seg = np.array([1, 2], "<u2")
    return _hair_bytes(2, 5, HAIR_SEGMENTS | HAIR_POINTS | HAIR_THICKNESS,
                       [seg, np.zeros((5, 3), "<f4"), np.ones(5, "<f4")])


@pytest.mark.parametrize("data, fragment", [
    (b"HAIX" + bytes(200), "no 'HAIR' signature"),
    (b"", "no 'HAIR' signature"),
    (b"HAIR" + bytes(20), "truncated .hair header"),
    (_valid_hair()[:-3], "truncated .hair file"),
    (_valid_hair() + b"\0", "unexpected bytes"),
    (_hair_bytes(1, 2, HAIR_SEGMENTS, [np.array([1], "<u2")]), "no points array"),
    (_hair_bytes(0, 0, HAIR_POINTS | 64, []), "unknown .hair array bits"),
    (_hair_bytes(2, 4, HAIR_SEGMENTS | HAIR_POINTS, [np.array([1, 2], "<u2"), np.zeros((4, 3), "<f4")]),
     "add up to 5 points"),
    (_hair_bytes(2, 4, HAIR_POINTS, [np.zeros((4, 3), "<f4")], d_seg=2), "header default"),
    (_hair_bytes(0xFFFFFFFF, 0xFFFFFFFF, HAIR_SEGMENTS | HAIR_POINTS, []), "truncated .hair file"),
    (_hair_bytes(0xFFFFFFFF, 1, HAIR_POINTS, [np.zeros((1, 3), "<f4")]), "header default"),
    (_hair_bytes(1, 2, HAIR_POINTS, [np.array([[0, 0, 0], [np.nan, 0, 0]], "<f4")], d_seg=1), "non-finite point"),
    (_hair_bytes(1, 2, HAIR_POINTS, [np.zeros((2, 3), "<f4")], d_seg=1, d_thick=-1.0), "default thickness"),
    (_hair_bytes(1, 1, HAIR_POINTS | HAIR_THICKNESS, [np.zeros((1, 3), "<f4"), np.array([-1], "<f4")]),
     "negative or non-finite width"),
])
def test_hair_reader_rejects_malformed_files(tmp_path, data, fragment):
    path = tmp_path / "bad.hair"
    path.write_bytes(data)
    t0 = time.perf_counter()
    with pytest.raises(InputError) as exc:
        read_hair(path)
    _one_line_error(exc, path, fragment)
    assert time.perf_counter() - t0 < 0.5  # absurd counts are rejected before any work


# --------------------------------------------------------------------------------------------
# USC-HairSalon .data
# --------------------------------------------------------------------------------------------


def test_usc_data_layout(tmp_path):
    s = Strands.from_list([np.array([[1, 2, 3], [4, 5, 6]], np.float32), np.zeros((0, 3)),
                           np.array([[7, 8, 9]], np.float32)])
    write_usc_data(tmp_path / "s.data", s)
    expected = (struct.pack("<i", 3) + struct.pack("<i6f", 2, 1, 2, 3, 4, 5, 6) + struct.pack("<i", 0)
                + struct.pack("<i3f", 1, 7, 8, 9))
    assert (tmp_path / "s.data").read_bytes() == expected


def _data_bytes(*words) -> bytes:
    return b"".join(struct.pack("<i", w) if isinstance(w, int) else struct.pack("<f", w) for w in words)


@pytest.mark.parametrize("data, fragment", [
    (b"", "truncated"),
    (b"\1\0", "truncated"),
    (_data_bytes(1, 1, 0.0, 0.0, 0.0) + b"\0", "not a multiple of 4"),
    (_data_bytes(-1), "negative strand count"),
    (_data_bytes(2**31 - 1, 0), "claims 2147483647 strands"),
    (_data_bytes(2, 1, 0.0, 0.0, 0.0, -5), "strand 1 has a negative point count"),
    (_data_bytes(2, 1, 0.0, 0.0, 0.0, 2**31 - 1, 0.0), "strand 1 claims 2147483647 points"),
    (_data_bytes(2, 1, 0.0, 0.0, 0.0), "strand 1 of 2 missing"),
    (_data_bytes(1, 1, 0.0, 0.0, 0.0, 0), "unexpected bytes"),
    (_data_bytes(1, 1, 0.0, float("inf"), 0.0), "non-finite point"),
])
def test_usc_data_reader_rejects_malformed_files(tmp_path, data, fragment):
    path = tmp_path / "bad.data"
    path.write_bytes(data)
    t0 = time.perf_counter()
    with pytest.raises(InputError) as exc:
        read_usc_data(path)
    _one_line_error(exc, path, fragment)
    assert time.perf_counter() - t0 < 0.5


# --------------------------------------------------------------------------------------------
# USD BasisCurves
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".usda", ".usdc"])
@pytest.mark.parametrize("kwargs", [{}, {"curve_type": "catmullRom"}])
def test_usd_file_passes_usdchecker_and_has_the_documented_layout(tmp_path, suffix, kwargs):
    from pxr import Sdf, Usd, UsdGeom

    s = _strands([4, 6, 2, 5])
    path = write_usd(tmp_path / f"s{suffix}", s, **kwargs)
    assert _usd_problems(path) == []
    stage = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(path)))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == PANOHEAD_METERS_PER_UNIT
    assert stage.GetDefaultPrim().GetPath() == "/Hair"
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Hair/Strands"))
    assert list(curves.GetCurveVertexCountsAttr().Get()) == [4, 6, 2, 5]
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.vertex
    if kwargs:
        assert (curves.GetTypeAttr().Get(), curves.GetBasisAttr().Get(), curves.GetWrapAttr().Get()) \
            == ("cubic", "catmullRom", "pinned")
    else:
        assert curves.GetTypeAttr().Get() == "linear"
    lo, hi = np.asarray(curves.GetExtentAttr().Get())
    assert (s.points >= lo).all() and (s.points <= hi).all()
    assert read_usd(path).identical(s)  # the cubic file keeps its control points exactly
    assert path.read_bytes().startswith(b"#usda 1.0" if suffix == ".usda" else b"PXR-USDC")


def test_usd_without_widths_gets_a_constant_default_and_still_passes(tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    path = write_usd(tmp_path / "s.usda", _strands([3, 3], widths=False, colors=False),
                     meters_per_unit=0.01, default_width=0.002)
    assert _usd_problems(path) == []
    stage = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(path)))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Hair/Strands"))
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.constant
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    back = read_usd(path)
    assert np.array_equal(back.widths, np.full(6, 0.002, np.float32)) and back.colors is None


def test_usd_rewrite_is_read_fresh(tmp_path):
    path = tmp_path / "s.usdc"
    write_usd(path, _strands([2, 2], seed=1))
    read_usd(path)
    write_usd(path, _strands([3, 3, 3], seed=2))  # same name: no stale cached layer may answer
    assert read_usd(path).identical(_strands([3, 3, 3], seed=2))


_USDA_HEAD = '#usda 1.0\n(\n    defaultPrim = "H"\n    upAxis = "Z"\n    metersPerUnit = 0.9\n)\n'


def test_usd_reader_applies_transforms_and_optionally_converts_the_frame(tmp_path):
    path = tmp_path / "z.usda"
    path.write_text(_USDA_HEAD + """def Xform "H" {
    double3 xformOp:translate = (1, 2, 3)
    uniform token[] xformOpOrder = ["xformOp:translate"]
    def BasisCurves "C" {
        uniform token type = "linear"
        int[] curveVertexCounts = [2]
        point3f[] points = [(0, 0, 0), (0, 1, 0)]
        float[] widths = [0.5, 0.25] (interpolation = "varying")
        color3f[] primvars:displayColor = [(0.5, 0.5, 0.5)] (interpolation = "constant")
    }
}
""")
    s = read_usd(path)
    assert np.array_equal(s.points, [[1, 2, 3], [1, 3, 3]]) and np.array_equal(s.widths, [0.5, 0.25])
    assert np.array_equal(s.colors, [[0.5, 0.5, 0.5]])
    c = read_usd(path, convert_frame=True)  # Z up → Y up, 0.9 m units → PanoHead units
    k = 0.9 / PANOHEAD_METERS_PER_UNIT
    np.testing.assert_allclose(c.points, np.array([[1, 3, -2], [1, 3, -3]]) * k, rtol=1e-6)
    np.testing.assert_allclose(c.widths, np.array([0.5, 0.25]) * k, rtol=1e-6)


def _curves(*lines: str) -> str:
    return 'def BasisCurves "H"\n{\n' + "".join(f"    {line}\n" for line in lines) + "}\n"


@pytest.mark.parametrize("body, fragment", [
    ('def Xform "H"\n{\n}\n', "no BasisCurves prim"),
    (_curves("int[] curveVertexCounts = [3]", "point3f[] points = [(0,0,0), (1,1,1)]"), "add up to 3"),
    (_curves("int[] curveVertexCounts = [-1, 3]", "point3f[] points = [(0,0,0), (1,1,1)]"),
     "negative curveVertexCounts"),
    (_curves("int[] curveVertexCounts = [2]", "point3f[] points = [(0,0,0), (1,1,1)]",
             "float[] widths = [1, 2, 3]"), "do not fit interpolation"),
    (_curves("int[] curveVertexCounts = [2]", "point3f[] points = [(0,0,0), (nan,1,1)]"), "non-finite point"),
    (_curves("int[] curveVertexCounts = [2"), "not a readable USD file"),
])
def test_usd_reader_rejects_malformed_files(tmp_path, body, fragment):
    path = tmp_path / "bad.usda"
    path.write_text(_USDA_HEAD + body)
    with pytest.raises(InputError) as exc:
        read_usd(path)
    _one_line_error(exc, path, fragment)


def test_usd_reader_rejects_truncated_and_garbage_crate_files(tmp_path):
    good = write_usd(tmp_path / "good.usdc", _strands([3, 4])).read_bytes()
    for i, data in enumerate([good[:len(good) // 2], good[:20], b"PXR-USDC" + bytes(100), b""]):
        path = tmp_path / f"bad{i}.usdc"
        path.write_bytes(data)
        with pytest.raises(InputError) as exc:
            read_usd(path)
        _one_line_error(exc, path, "not a readable USD file")


# --------------------------------------------------------------------------------------------
# PLY polylines
# --------------------------------------------------------------------------------------------


def _ply_header_lines(path: Path) -> list[str]:
    data = path.read_bytes()
    return data[:data.index(b"end_header\n")].decode().splitlines()


def test_ply_polyline_layout(tmp_path):
    s = _strands([3, 1, 2])
    write_ply_strands(tmp_path / "s.ply", s, comment="seed 7")
    lines = _ply_header_lines(tmp_path / "s.ply")
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"]
    assert lines[-9:] == ["element vertex 6", "property float x", "property float y", "property float z",
                          "property float width", "property int strand_id",
                          "element edge 3", "property int vertex1", "property int vertex2"]
    assert "comment strands 3 points 6" in lines and "comment seed 7" in lines
    data = (tmp_path / "s.ply").read_bytes()
    edges = np.frombuffer(data[-24:], "<i4").reshape(3, 2)
    assert np.array_equal(edges, [[0, 1], [1, 2], [4, 5]])
    write_ply_strands(tmp_path / "u.ply", _strands([4, 4], widths=False))
    lines = _ply_header_lines(tmp_path / "u.ply")
    assert "comment points_per_strand 4" in lines and "property float width" not in lines


def _ply(tmp_path: Path, vertex_props: list[str], vrec: np.ndarray, edges: np.ndarray | None = None,
         fmt: str = "binary_little_endian", extra: bytes = b"") -> Path:
    lines = ["ply", f"format {fmt} 1.0", f"element vertex {len(vrec)}"]
    lines += [f"property {p}" for p in vertex_props]
    if edges is not None:
        lines += [f"element edge {len(edges)}", "property int vertex1", "property int vertex2"]
    lines.append("end_header")
    path = tmp_path / "t.ply"
    body = vrec.tobytes() + (np.asarray(edges, "<i4").tobytes() if edges is not None else b"")
    path.write_bytes(("\n".join(lines) + "\n").encode() + body + extra)
    return path


def test_ply_reader_structure_from_ids_length_or_reversed_edges(tmp_path):
    xyz = np.random.default_rng(3).normal(size=(6, 3)).astype("<f4")
    only_xyz = _ply(tmp_path, ["float x", "float y", "float z"], xyz)
    with pytest.raises(InputError, match="strand structure unknown"):
        read_ply_strands(only_xyz)
    s = read_ply_strands(only_xyz, points_per_strand=3)
    assert np.array_equal(s.counts, [3, 3]) and s.points.tobytes() == xyz.tobytes()
    with pytest.raises(InputError, match="not strands of 4 points"):
        read_ply_strands(only_xyz, points_per_strand=4)
    rec = np.empty(6, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("strand_id", "<i4")])
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["strand_id"] = [0, 0, 5, 5, 5, 9]
    with_ids = _ply(tmp_path, ["float x", "float y", "float z", "int strand_id"], rec)
    assert np.array_equal(read_ply_strands(with_ids).counts, [2, 3, 1])
    rev = _ply(tmp_path, ["float x", "float y", "float z"], xyz, np.array([[1, 0], [3, 2], [4, 3]]))
    assert np.array_equal(read_ply_strands(rev).counts, [2, 3, 1])
    d = np.empty(2, [("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
    d["x"], d["y"], d["z"] = 0.1, 0.2, 0.3
    dbl = _ply(tmp_path, ["double x", "double y", "double z"], d, np.array([[0, 1]]))
    assert np.array_equal(read_ply_strands(dbl).points, np.float32([[0.1, 0.2, 0.3]] * 2))


def _xyz(n: int) -> np.ndarray:
    return np.zeros((n, 3), "<f4")


@pytest.mark.parametrize("make, fragment", [
    (lambda t: _ply(t, ["float x", "float y", "float z"], _xyz(3), np.array([[0, 2]])), "consecutive"),
    (lambda t: _ply(t, ["float x", "float y", "float z"], _xyz(3), np.array([[0, 1], [1, 0]])), "repeated"),
    (lambda t: _ply(t, ["float x", "float y", "float z"], _xyz(3), np.array([[2, 3]])), "out of range"),
    (lambda t: _ply(t, ["float x", "float y", "float z"], _xyz(3), np.array([[-1, 0]])), "out of range"),
    (lambda t: _ply(t, ["float x", "float y", "float z"], _xyz(3), fmt="ascii"), "binary little-endian"),
    (lambda t: _ply(t, ["float x", "float y"], np.zeros((3, 2), "<f4")), "x, y, z"),
    (lambda t: _ply(t, ["float x", "float y", "float z"], _xyz(3), np.array([[0, 1]]), extra=b"!"),
     "unexpected bytes"),
    (lambda t: _ply(t, ["float x", "float y", "float z", "list uchar int v"], _xyz(3)), "unsupported property"),
    (lambda t: _ply(t, ["float x", "float y", "float z", "float x"], _xyz(3)[:, :2]), "bad properties"),
    (lambda t: _ply(t, ["float x", "float y", "float z", "float width"],
                    np.array([[0, 0, 0, -1.0]], "<f4"), np.zeros((0, 2))), "negative or non-finite width"),
])
def test_ply_reader_rejects_malformed_files(tmp_path, make, fragment):
    path = make(tmp_path)
    with pytest.raises(InputError) as exc:
        read_ply_strands(path)
    _one_line_error(exc, path, fragment)


def test_ply_reader_rejects_truncation_huge_counts_and_disagreeing_ids(tmp_path):
    good = write_ply_strands(tmp_path / "g.ply", _strands([3, 2])).read_bytes()
    cases = {
        "truncated PLY file": good[:-1],
        "not a PLY file": good[:good.index(b"end_header")],
        "malformed PLY element": good.replace(b"element vertex 5", b"element vertex -5"),
    }
    huge = good.replace(b"element vertex 5", b"element vertex 99999999999999999999")
    cases["truncated PLY file (element 'vertex'"] = huge
    # Ids that say (2, 3) while edges say (3, 2).
    sid = good.index(b"end_header\n") + len(b"end_header\n")
    rec = np.frombuffer(good, [("p", "<f4", 4), ("s", "<i4")], 5, sid).copy()
    rec["s"] = [0, 0, 1, 1, 1]
    cases["disagree"] = good[:sid] + rec.tobytes() + good[sid + rec.nbytes:]
    for fragment, data in cases.items():
        path = tmp_path / "bad.ply"
        path.write_bytes(data)
        with pytest.raises(InputError) as exc:
            read_ply_strands(path)
        _one_line_error(exc, path, fragment)


def test_mesh_ply_still_round_trips_through_the_shared_header_code(tmp_path):
    rng = np.random.default_rng(0)
    v, f = rng.random((20, 3)).astype(np.float32), rng.integers(0, 20, (10, 3))
    write_ply(tmp_path / "m.ply", v, f, {"hair": rng.random(20), "orientation": rng.random((20, 3))}, "a\nb")
    lines = _ply_header_lines(tmp_path / "m.ply")
    assert lines[:4] == ["ply", "format binary_little_endian 1.0", "comment a", "comment b"]
    v2, f2, props = read_ply(tmp_path / "m.ply")
    assert v2.tobytes() == v.tobytes() and np.array_equal(f2, f)
    assert set(props) == {"hair", "orientation_0", "orientation_1", "orientation_2"}


# --------------------------------------------------------------------------------------------
# Fuzzing the binary readers
# --------------------------------------------------------------------------------------------

_FUZZ_STRANDS = {
    "varying": _strands([3, 1, 4, 2], seed=5),
    "uniform": _strands([3, 3, 3], seed=6, colors=False),
}
_READ = {".hair": read_hair, ".data": read_usc_data, ".ply": read_ply_strands}
_SIGNATURES = {".hair": b"HAIR", ".data": b"", ".ply": b"ply\nformat binary_little_endian 1.0\n"}


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def valid_files(fuzz_dir) -> dict[tuple[str, str], bytes]:
    out = {}
    for suffix in _READ:
        for name, s in _FUZZ_STRANDS.items():
            out[suffix, name] = write_strands(fuzz_dir / f"valid_{name}{suffix}", s).read_bytes()
    return out


def _check_reader(path: Path, data: bytes, suffix: str) -> None:
    """Parse ``data`` as ``suffix``: a consistent Strands or a one-line InputError, small memory."""
    path.write_bytes(data)
    tracemalloc.start()
    try:
        s = _READ[suffix](path)
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        assert peak < 4 * 2**20 + 64 * len(data), peak  # never allocates from a corrupt count
    assert s.points.dtype == np.float32 and s.points.shape == (int(s.counts.sum()), 3)
    assert s.counts.dtype == np.int64 and (s.counts >= 0).all() and np.isfinite(s.points).all()
    if s.widths is not None:
        assert s.widths.shape == (s.num_points,) and (s.widths >= 0).all()
    if s.colors is not None:
        assert s.colors.shape == (s.num_strands, 3)


_FUZZ = settings(max_examples=120, deadline=None, database=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
_INTERESTING = st.sampled_from([0, 1, 2, 3, 4, 5, 0xFFFF, 0x10000, 2**31 - 1, 2**31, 2**32 - 1]) \
    | st.integers(0, 2**32 - 1)


@pytest.mark.parametrize("suffix", list(_READ))
@_FUZZ
@given(data=st.binary(max_size=400), signed=st.booleans())
def test_fuzz_random_bytes(fuzz_dir, suffix, data, signed):
    if signed:
        data = _SIGNATURES[suffix] + data
    _check_reader(fuzz_dir / f"random{suffix}", data, suffix)


@pytest.mark.parametrize("suffix", list(_READ))
@_FUZZ
@given(which=st.sampled_from(list(_FUZZ_STRANDS)),
       ops=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 2**20), _INTERESTING), min_size=1, max_size=4))
def test_fuzz_mutated_valid_files(fuzz_dir, valid_files, suffix, which, ops):
    buf = bytearray(valid_files[suffix, which])
    for kind, pos, value in ops:
        i = pos % (len(buf) + 1)
        if kind == 0 and buf:  # flip bits of one byte
            buf[i % len(buf)] ^= value % 255 + 1
        elif kind == 1:  # truncate
            del buf[i:]
        elif kind == 2:  # insert a few bytes
            buf[i:i] = value.to_bytes(4, "little")[: value % 5]
        else:  # overwrite a 32-bit word (a count, a bit field, a coordinate)
            buf[i:i + 4] = struct.pack("<I", value)
    _check_reader(fuzz_dir / f"mutated{suffix}", bytes(buf), suffix)


@_FUZZ
@given(which=st.sampled_from(list(_FUZZ_STRANDS)),
       fields=st.dictionaries(st.sampled_from([4, 8, 12, 16, 20, 24, 28]), _INTERESTING, min_size=1))
def test_fuzz_hair_header_fields(fuzz_dir, valid_files, which, fields):
    buf = bytearray(valid_files[".hair", which])
    for offset, value in fields.items():
        buf[offset:offset + 4] = struct.pack("<I", value)
    _check_reader(fuzz_dir / "header.hair", bytes(buf), ".hair")


@_FUZZ
@given(which=st.sampled_from(list(_FUZZ_STRANDS)), vertex=_INTERESTING, edge=_INTERESTING,
       swap=st.booleans())
def test_fuzz_ply_element_counts(fuzz_dir, valid_files, which, vertex, edge, swap):
    data = valid_files[".ply", which]
    data = re.sub(rb"element vertex \d+", b"element vertex %d" % vertex, data, count=1)
    data = re.sub(rb"element edge \d+", b"element edge %d" % edge, data, count=1)
    if swap:
        data = data.replace(b"property int vertex1", b"property uchar vertex1")
    _check_reader(fuzz_dir / "counts.ply", data, ".ply")
