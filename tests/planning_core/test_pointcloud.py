"""PLY / PCD reading: every encoding, extra properties and elements, and malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planning_core.errors import PlanningError
from planning_core.pointcloud import (
    PointCloudError,
    lzf_decompress,
    read_point_cloud,
    write_pcd,
    write_ply,
)

RNG = np.random.default_rng(7)
PTS = RNG.uniform(-20, 20, size=(257, 3))


def lzf_compress(data: bytes) -> bytes:
    """An independent greedy LZF compressor (hash of 3 bytes → last position), liblzf format."""
    out = bytearray()
    lit = bytearray()
    table: dict[bytes, int] = {}
    i, n = 0, len(data)

    def flush() -> None:
        for s in range(0, len(lit), 32):
            part = lit[s : s + 32]
            out.append(len(part) - 1)
            out.extend(part)
        lit.clear()

    while i < n:
        key = data[i : i + 3]
        ref = table.get(key) if len(key) == 3 else None
        table[key] = i
        if ref is not None and i - ref - 1 < 8192:
            length = 3
            while i + length < n and length < 264 and data[ref + length] == data[i + length]:
                length += 1
            flush()
            off = i - ref - 1
            ln = length - 2
            if ln < 7:
                out.append((ln << 5) | (off >> 8))
            else:
                out.append((7 << 5) | (off >> 8))
                out.append(ln - 7)
            out.append(off & 0xFF)
            i += length
        else:
            lit.append(data[i])
            i += 1
    flush()
    return bytes(out)


def _write(tmp_path: Path, name: str, data: bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


# ---------------------------------------------------------------- writers round trip


@pytest.mark.parametrize("binary", [True, False])
def test_ply_writer_round_trip(tmp_path: Path, binary: bool) -> None:
    p = tmp_path / "a.ply"
    write_ply(p, PTS, binary=binary)
    got = read_point_cloud(p)
    assert got.dtype == np.float64 and got.shape == PTS.shape and got.flags.c_contiguous
    np.testing.assert_array_equal(got, PTS)


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_pcd_writer_round_trip(tmp_path: Path, data: str) -> None:
    p = tmp_path / "a.pcd"
    write_pcd(p, PTS, data=data)
    np.testing.assert_array_equal(read_point_cloud(p), PTS)


def test_empty_cloud_round_trip(tmp_path: Path) -> None:
    write_ply(tmp_path / "e.ply", np.zeros((0, 3)))
    write_pcd(tmp_path / "e.pcd", np.zeros((0, 3)), data="binary")
    assert read_point_cloud(tmp_path / "e.ply").shape == (0, 3)
    assert read_point_cloud(tmp_path / "e.pcd").shape == (0, 3)


def test_writers_reject_bad_shape(tmp_path: Path) -> None:
    with pytest.raises(PointCloudError, match=r"\(M, 3\)"):
        write_ply(tmp_path / "x.ply", np.zeros((4, 2)))
    with pytest.raises(PointCloudError, match="data must be"):
        write_pcd(tmp_path / "x.pcd", PTS, data="binary_compressed")


# ---------------------------------------------------------------- hand-made PLY

VERTEX_PROPS = [("red", "uchar", "u1"), ("x", "float", "f4"), ("idx", "int", "i4"),
                ("y", "double", "f8"), ("s", "short", "i2"), ("z", "float", "f4")]
PLY_HEADER = """ply
format {fmt} 1.0
comment made by hand
obj_info scanner 3
element camera 2
property float view_px
property uchar flag
element edge 2
property list ushort short vertex_index
property short weight
element vertex {n}
{vprops}
element face 3
property list uchar int vertex_indices
end_header
"""


def _ply_vertex_rows(endian: str, pts: np.ndarray) -> np.ndarray:
    dt = np.dtype([(name, endian + code) for name, _, code in VERTEX_PROPS])
    rows = np.zeros(len(pts), dtype=dt)
    rows["red"] = 200
    rows["idx"] = np.arange(len(pts))
    rows["s"] = -3
    for k, a in enumerate("xyz"):
        rows[a] = pts[:, k]
    return rows


@pytest.mark.parametrize(("fmt", "endian"), [("binary_little_endian", "<"),
                                             ("binary_big_endian", ">")])
def test_ply_binary_extra_properties_and_elements(tmp_path: Path, fmt: str, endian: str) -> None:
    pts = PTS[:50]
    vprops = "\n".join(f"property {t} {n}" for n, t, _ in VERTEX_PROPS)
    header = PLY_HEADER.format(fmt=fmt, n=len(pts), vprops=vprops).encode()
    camera = np.array([(1.5, 1), (2.5, 0)], dtype=[("v", endian + "f4"), ("f", "u1")]).tobytes()
    # 'edge' rows have variable length: a list of 2 then 4 int16, each followed by a short.
    edge = b"".join(
        np.array([len(v)], endian + "u2").tobytes() + np.array(v, endian + "i2").tobytes()
        + np.array([w], endian + "i2").tobytes()
        for v, w in (([30, 31], 7), ([40, 41, 42, 43], 8))
    )
    faces = b"".join(np.array([3], "u1").tobytes() + np.array([0, 1, 2], endian + "i4").tobytes()
                     for _ in range(3))
    body = camera + edge + _ply_vertex_rows(endian, pts).tobytes() + faces
    got = read_point_cloud(_write(tmp_path, "h.ply", header + body))
    # x and z are stored as float32.
    expected = np.stack([pts[:, 0].astype("f4"), pts[:, 1], pts[:, 2].astype("f4")], axis=1)
    np.testing.assert_array_equal(got, expected)


def test_ply_ascii_extra_properties_and_elements(tmp_path: Path) -> None:
    pts = np.round(PTS[:20], 4)
    vprops = "\n".join(f"property {t} {n}" for n, t, _ in VERTEX_PROPS)
    header = PLY_HEADER.format(fmt="ascii", n=len(pts), vprops=vprops)
    lines = ["1.5 1", "2.5 0", "2 0 1 7", "4 0 1 2 3 8"]
    lines += [f"200 {x} {k} {y} -3 {z}" for k, (x, y, z) in enumerate(pts)]
    lines += ["3 0 1 2"] * 3
    got = read_point_cloud(_write(tmp_path, "a.ply", (header + "\n".join(lines) + "\n").encode()))
    np.testing.assert_allclose(got, pts, rtol=0, atol=0)


def test_ply_integer_coordinates_and_crlf(tmp_path: Path) -> None:
    header = (b"ply\r\nformat binary_little_endian 1.0\r\nelement vertex 3\r\n"
              b"property int z\r\nproperty uchar q\r\nproperty short y\r\nproperty int x\r\n"
              b"end_header\r\n")
    rows = np.array([(3, 9, -2, 1), (6, 9, 5, -4), (0, 9, 0, 0)],
                    dtype=[("z", "<i4"), ("q", "u1"), ("y", "<i2"), ("x", "<i4")])
    got = read_point_cloud(_write(tmp_path, "i.ply", header + rows.tobytes()))
    np.testing.assert_array_equal(got, [[1, -2, 3], [-4, 5, 6], [0, 0, 0]])
    assert got.dtype == np.float64


# ---------------------------------------------------------------- hand-made PCD

PCD_FIELDS = [("intensity", 4, "F", 1), ("x", 4, "F", 1), ("normal", 4, "F", 3),
              ("y", 8, "F", 1), ("rgb", 4, "U", 1), ("z", 4, "F", 1), ("ring", 2, "U", 1)]


def _pcd_header(n: int, data: str) -> bytes:
    return (
        "# .PCD v0.7 - hand made\nVERSION 0.7\n"
        f"FIELDS {' '.join(f[0] for f in PCD_FIELDS)}\n"
        f"SIZE {' '.join(str(f[1]) for f in PCD_FIELDS)}\n"
        f"TYPE {' '.join(f[2] for f in PCD_FIELDS)}\n"
        f"COUNT {' '.join(str(f[3]) for f in PCD_FIELDS)}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    ).encode()


def _pcd_dtype() -> np.dtype:
    kinds = {"F": "f", "U": "u", "I": "i"}
    return np.dtype([(name, f"<{kinds[t]}{s}", (c,)) if c > 1 else (name, f"<{kinds[t]}{s}")
                     for name, s, t, c in PCD_FIELDS])


def _pcd_rows(pts: np.ndarray) -> np.ndarray:
    rows = np.zeros(len(pts), dtype=_pcd_dtype())
    rows["intensity"] = 0.5
    rows["normal"] = [0.0, 0.0, 1.0]
    rows["rgb"] = 0xFF8800
    rows["ring"] = np.arange(len(pts)) % 16
    for k, a in enumerate("xyz"):
        rows[a] = pts[:, k]
    return rows


def _expected_pcd(pts: np.ndarray) -> np.ndarray:
    return np.stack([pts[:, 0].astype("f4"), pts[:, 1], pts[:, 2].astype("f4")], axis=1)


def test_pcd_binary_extra_fields(tmp_path: Path) -> None:
    pts = PTS[:40]
    data = _pcd_header(len(pts), "binary") + _pcd_rows(pts).tobytes()
    np.testing.assert_array_equal(read_point_cloud(_write(tmp_path, "b.pcd", data)),
                                  _expected_pcd(pts))


def test_pcd_ascii_extra_fields(tmp_path: Path) -> None:
    pts = np.round(PTS[:15], 3)
    lines = [f"0.5 {x} 0 0 1 {y} 16746496 {z} {k % 16}" for k, (x, y, z) in enumerate(pts)]
    data = _pcd_header(len(pts), "ascii") + ("\n".join(lines) + "\n").encode()
    np.testing.assert_array_equal(read_point_cloud(_write(tmp_path, "a.pcd", data)), pts)


def _column_major(rows: np.ndarray) -> bytes:
    """PCL's binary_compressed layout: each field's values for all points, field after field."""
    return b"".join(np.ascontiguousarray(rows[name]).tobytes() for name in rows.dtype.names)


def test_pcd_binary_compressed(tmp_path: Path) -> None:
    pts = np.repeat(PTS[:30], 4, axis=0)  # repetitive so the compressor emits back-references
    raw = _column_major(_pcd_rows(pts))
    comp = lzf_compress(raw)
    assert len(comp) < len(raw) // 2
    assert lzf_decompress(comp, len(raw)) == raw
    sizes = np.array([len(comp), len(raw)], "<u4").tobytes()
    data = _pcd_header(len(pts), "binary_compressed") + sizes + comp
    np.testing.assert_array_equal(read_point_cloud(_write(tmp_path, "c.pcd", data)),
                                  _expected_pcd(pts))


def test_lzf_hand_built_literal() -> None:
    # literal "abc"; back-reference, distance 3, length 9 (long form: 7 + extra byte 0, + 2)
    assert lzf_decompress(b"\x02abc\xe0\x00\x02", 12) == b"abcabcabcabc"
    # literal "x"; short back-reference (length 1 + 2), distance 1: overlapping run
    assert lzf_decompress(b"\x00x\x20\x00", 4) == b"xxxx"
    with pytest.raises(PointCloudError, match="before the start"):
        lzf_decompress(b"\x00x\x20\x05", 4)
    with pytest.raises(PointCloudError, match="decoded 4 bytes"):
        lzf_decompress(b"\x00x\x20\x00", 5)
    with pytest.raises(PointCloudError, match="literal run"):
        lzf_decompress(b"\x05ab", 6)


# ---------------------------------------------------------------- bad files


def _good_ply(n: int = 5) -> bytes:
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n").encode()
    return header + np.zeros((n, 3), "<f4").tobytes()


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        (b"", "unknown point-cloud format"),
        (b"\x89PNG\r\n\x1a\n....", "unknown point-cloud format"),
        (b"plyx\nformat ascii 1.0\n", "unknown point-cloud format"),
        (_good_ply()[:-1], "truncated"),
        (_good_ply().replace(b"end_header\n", b""), "not terminated"),
        (_good_ply().replace(b"property float z\n", b""), "no 'z' field"),
        (_good_ply().replace(b"vertex", b"points"), "no vertex element"),
        (_good_ply().replace(b"float y", b"float16 y"), "not a PLY type"),
        (_good_ply().replace(b"binary_little_endian", b"binary_middle_endian"), "format"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n1 2 3\n", "truncated"),
        (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n1 2 3\n4 5\n", "expected 3 values"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
         b"property float z\nend_header\n1 2 abc\n", "non-numeric"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty list uchar float x\n"
         b"property float y\nproperty float z\nend_header\n1 1 2 3\n", "list properties"),
    ],
)
def test_bad_ply(tmp_path: Path, content: bytes, pattern: str) -> None:
    with pytest.raises(PointCloudError, match=pattern):
        read_point_cloud(_write(tmp_path, "bad.ply", content))


def _good_pcd(mode: str = "binary", n: int = 4) -> bytes:
    return (f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\n"
            f"HEIGHT 1\nPOINTS {n}\nDATA {mode}\n").encode() + np.ones((n, 3), "<f4").tobytes()


def _compressed_pcd(n: int = 4, raw_size: int | None = None, cut: int = 0) -> bytes:
    raw = np.ones((3, n), "<f4").tobytes()
    comp = lzf_compress(raw)
    sizes = np.array([len(comp), len(raw) if raw_size is None else raw_size], "<u4").tobytes()
    head = _good_pcd("binary_compressed", n).split(b"DATA binary_compressed\n")[0]
    data = head + b"DATA binary_compressed\n" + sizes + comp
    return data[: len(data) - cut]


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        (_good_pcd()[:-3], "truncated"),
        (_good_pcd().replace(b"DATA binary\n", b""), "not terminated"),
        (_good_pcd().replace(b"FIELDS x y z", b"FIELDS x q z"), "no 'y' field"),
        (_good_pcd().replace(b"SIZE 4 4 4\n", b""), "no SIZE line"),
        (_good_pcd().replace(b"SIZE 4 4 4", b"SIZE 4 4"), "differ in length"),
        (_good_pcd().replace(b"TYPE F F F", b"TYPE F Q F"), "bad SIZE/TYPE/COUNT"),
        (_good_pcd().replace(b"COUNT 1 1 1", b"COUNT 1 2 1"), "COUNT 1"),
        (_good_pcd().replace(b"DATA binary", b"DATA zipped"), "unsupported PCD DATA"),
        (_good_pcd().replace(b"POINTS 4", b"POINTS four"), "POINTS"),
        (_good_pcd("ascii").split(b"DATA ascii\n")[0] + b"DATA ascii\n1 2 3\n", "truncated"),
        (_compressed_pcd(cut=2), "truncated"),
        (_compressed_pcd(raw_size=40), "raw size"),
        (_good_pcd("binary_compressed")[:-44], "no size words"),
    ],
)
def test_bad_pcd(tmp_path: Path, content: bytes, pattern: str) -> None:
    with pytest.raises(PointCloudError, match=pattern):
        read_point_cloud(_write(tmp_path, "bad.pcd", content))


def test_compressed_helper_is_valid(tmp_path: Path) -> None:
    """The bad-file cases above differ from a readable file only in the defect they test."""
    got = read_point_cloud(_write(tmp_path, "ok.pcd", _compressed_pcd()))
    np.testing.assert_array_equal(got, np.ones((4, 3)))
    np.testing.assert_array_equal(read_point_cloud(_write(tmp_path, "ok2.pcd", _good_pcd())),
                                  np.ones((4, 3)))
    assert read_point_cloud(_write(tmp_path, "ok.ply", _good_ply())).shape == (5, 3)


def test_error_is_a_planning_error_and_missing_file_is_oserror(tmp_path: Path) -> None:
    assert issubclass(PointCloudError, PlanningError)
    with pytest.raises(OSError):
        read_point_cloud(tmp_path / "nope.ply")


def test_mission_loads_point_cloud_paths(tmp_path: Path) -> None:
    """The mission parser resolves a relative path, reads it, and names the field on failure."""
    from planning_core.mission import MissionError, parse_mission

    pts = np.array([[5.0, 5.0, 1.0], [6.0, 5.0, 1.0]])
    write_pcd(tmp_path / "site.pcd", pts, data="binary")
    (tmp_path / "broken.ply").write_bytes(_good_ply()[:-4])

    def doc(path: str) -> dict:
        return {
            "schema": "corridor-gcs/mission/v1",
            "map": {"bounds": {"min": [0, 0, 0], "max": [10, 10, 3]}, "resolution_m": 0.2,
                    "point_cloud": {"path": path}},
            "vehicles": [{"id": "a", "start": [1, 1, 1], "goal": [9, 9, 1], "radius_m": 0.3,
                          "v_max": 2, "a_max": 2}],
        }

    mission = parse_mission(doc("site.pcd"), base_dir=tmp_path)
    np.testing.assert_array_equal(mission.map.points_m, pts)
    with pytest.raises(MissionError, match=r"map\.point_cloud\.path: .*truncated"):
        parse_mission(doc("broken.ply"), base_dir=tmp_path)
