"""Point-cloud obstacle maps: read PLY and PCD files into an (M, 3) float64 array of metres.

Supported:
- PLY: `ascii`, `binary_little_endian`, `binary_big_endian`; the `vertex` element's x, y, z
  may sit anywhere among other scalar properties of any PLY type; other elements (before or
  after `vertex`, with or without list properties) are skipped.
- PCD (v0.5/0.7): `DATA ascii`, `binary` and `binary_compressed` (LZF, decoded here in pure
  Python); FIELDS/SIZE/TYPE/COUNT with x, y, z among other fields.

The format is told by the file's magic (`ply` line, or a PCD header), not by its extension.
Points are returned as they are stored (NaN entries of organised PCD clouds included; the
mission parser rejects them). Malformed files raise `PointCloudError`; I/O failures raise
`OSError` unchanged.
"""

from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np

from planning_core.errors import PlanningError


class PointCloudError(PlanningError):
    """A point-cloud file is malformed, truncated, or in an unsupported format."""


_PLY_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_PCD_TYPES = {"F": "f", "I": "i", "U": "u"}


def read_point_cloud(path: Path) -> np.ndarray:
    """Read a PLY or PCD file; return its points as a C-contiguous (M, 3) float64 array, metres."""
    data = Path(path).read_bytes()
    head = data[:64].lstrip()
    if data.startswith(b"ply") and data[3:4] in (b"\n", b"\r"):
        return _read_ply(data)
    if head.startswith((b"#", b"VERSION", b"FIELDS")):
        return _read_pcd(data)
    raise PointCloudError(
        f"unknown point-cloud format (expected a PLY or PCD header, file starts {data[:16]!r})"
    )


# ---------------------------------------------------------------- header helpers


def _split_header(data: bytes, last_keyword: bytes, what: str) -> tuple[list[str], int]:
    """Header lines up to and including the first line starting with `last_keyword`.

    Returns (lines, offset of the first byte after that line).
    """
    pos = 0
    lines: list[str] = []
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise PointCloudError(
                f"{what} header is not terminated by a {last_keyword.decode()} line"
            )
        raw = data[pos:end]
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise PointCloudError(f"{what} header holds non-ASCII bytes: {raw[:40]!r}") from None
        lines.append(line)
        pos = end + 1
        if line.split(maxsplit=1)[:1] == [last_keyword.decode()]:
            return lines, pos


def _xyz(columns: np.ndarray, names: list[str], what: str) -> np.ndarray:
    """Pick the x, y, z columns of a structured array (fields named by `names`) as (M, 3) f8."""
    out = np.empty((len(columns), 3), dtype=np.float64)
    for k, axis in enumerate("xyz"):
        if axis not in names:
            raise PointCloudError(f"{what} has no '{axis}' field (fields: {' '.join(names)})")
        out[:, k] = columns[f"f{names.index(axis)}"]
    return out


# ---------------------------------------------------------------- PLY


class _PlyElement:
    def __init__(self, name: str, count: int) -> None:
        self.name = name
        self.count = count
        # (name, scalar dtype code) or (name, (count dtype code, item dtype code)) for lists
        self.props: list[tuple[str, str | tuple[str, str]]] = []

    @property
    def has_list(self) -> bool:
        return any(isinstance(t, tuple) for _, t in self.props)


def _ply_type(name: str) -> str:
    if name not in _PLY_TYPES:
        raise PointCloudError(f"PLY property type {name!r} is not a PLY type")
    return _PLY_TYPES[name]


def _parse_ply_header(lines: list[str]) -> tuple[str, list[_PlyElement]]:
    fmt: str | None = None
    elements: list[_PlyElement] = []
    for line in lines[1:-1]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in _PLY_FORMATS:
                raise PointCloudError(f"unsupported PLY format line {line!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise PointCloudError(f"bad PLY element line {line!r}")
            elements.append(_PlyElement(tok[1], int(tok[2])))
        elif tok[0] == "property":
            if not elements:
                raise PointCloudError(f"PLY property before any element: {line!r}")
            if len(tok) == 5 and tok[1] == "list":
                elements[-1].props.append((tok[4], (_ply_type(tok[2]), _ply_type(tok[3]))))
            elif len(tok) == 3:
                elements[-1].props.append((tok[2], _ply_type(tok[1])))
            else:
                raise PointCloudError(f"bad PLY property line {line!r}")
        else:
            raise PointCloudError(f"unknown PLY header line {line!r}")
    if fmt is None:
        raise PointCloudError("PLY header has no format line")
    return fmt, elements


def _read_ply(data: bytes) -> np.ndarray:
    lines, offset = _split_header(data, b"end_header", "PLY")
    fmt, elements = _parse_ply_header(lines)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise PointCloudError(f"PLY file has no vertex element (elements: {' '.join(names)})")
    vertex = elements[names.index("vertex")]
    if vertex.has_list:
        raise PointCloudError("PLY vertex element with list properties is not supported")
    before = elements[: names.index("vertex")]
    prop_names = [p for p, _ in vertex.props]
    if fmt == "ascii":
        return _read_ply_ascii(data[offset:], before, vertex, prop_names)
    endian = _PLY_FORMATS[fmt]
    for elem in before:
        offset = _skip_binary_element(data, offset, elem, endian)
    # `vertex.has_list` is False here, so every property type is a scalar dtype code (str).
    dtype = np.dtype([(f"f{k}", endian + cast(str, t)) for k, (_, t) in enumerate(vertex.props)])
    need = vertex.count * dtype.itemsize
    if len(data) - offset < need:
        raise PointCloudError(
            f"PLY vertex data truncated: need {need} bytes for {vertex.count} vertices, "
            f"file has {len(data) - offset}"
        )
    rows = np.frombuffer(data, dtype=dtype, count=vertex.count, offset=offset)
    return _xyz(rows, prop_names, "PLY vertex element")


def _skip_binary_element(data: bytes, offset: int, elem: _PlyElement, endian: str) -> int:
    """Offset just past a binary element's rows (elements before `vertex` only)."""
    if not elem.has_list:
        size = sum(np.dtype(t).itemsize for _, t in elem.props) * elem.count
        if offset + size > len(data):
            raise PointCloudError(f"PLY element {elem.name!r} truncated")
        return offset + size
    # Rows of a list element have variable length: walk them (rare before `vertex`).
    for _ in range(elem.count):
        for _, t in elem.props:
            if isinstance(t, tuple):
                cdt = np.dtype(endian + t[0])
                if offset + cdt.itemsize > len(data):
                    raise PointCloudError(f"PLY element {elem.name!r} truncated")
                n = int(np.frombuffer(data, dtype=cdt, count=1, offset=offset)[0])
                offset += cdt.itemsize + n * np.dtype(t[1]).itemsize
            else:
                offset += np.dtype(t).itemsize
        if offset > len(data):
            raise PointCloudError(f"PLY element {elem.name!r} truncated")
    return offset


def _read_ply_ascii(
    body: bytes, before: list[_PlyElement], vertex: _PlyElement, prop_names: list[str]
) -> np.ndarray:
    lines = [ln for ln in body.split(b"\n") if ln.strip()]
    start = sum(e.count for e in before)  # one row per line in ASCII PLY
    rows = lines[start : start + vertex.count]
    if len(rows) < vertex.count:
        raise PointCloudError(
            f"PLY vertex data truncated: {vertex.count} vertices declared, {len(rows)} found"
        )
    table = _ascii_table(rows, len(prop_names), "PLY vertex")
    idx = [_index(prop_names, a, "PLY vertex element") for a in "xyz"]
    return np.ascontiguousarray(table[:, idx])


def _index(names: list[str], axis: str, what: str) -> int:
    if axis not in names:
        raise PointCloudError(f"{what} has no '{axis}' field (fields: {' '.join(names)})")
    return names.index(axis)


def _ascii_table(rows: list[bytes], ncols: int, what: str) -> np.ndarray:
    """Parse whitespace-separated numeric rows into an (len(rows), ncols) float64 table."""
    tokens = b" ".join(rows).split()
    if len(tokens) != len(rows) * ncols:
        raise PointCloudError(
            f"{what} data: expected {ncols} values on each of {len(rows)} lines, "
            f"got {len(tokens)} values"
        )
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError as exc:
        raise PointCloudError(f"{what} data holds a non-numeric value ({exc})") from None
    return values.reshape(len(rows), ncols)


# ---------------------------------------------------------------- PCD


def _parse_pcd_header(lines: list[str]) -> dict[str, list[str]]:
    header: dict[str, list[str]] = {}
    for line in lines:
        tok = line.split()
        if not tok or tok[0].startswith("#"):
            continue
        header[tok[0].upper()] = tok[1:]
    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in header:
            raise PointCloudError(f"PCD header has no {key} line")
    return header


def _pcd_layout(header: dict[str, list[str]]) -> tuple[list[str], list[np.dtype], int]:
    """(field names, per-field dtype (a sub-array dtype when COUNT > 1), number of points)."""
    names, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
    counts = header.get("COUNT", ["1"] * len(names))
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise PointCloudError("PCD header: FIELDS, SIZE, TYPE and COUNT differ in length")
    dtypes: list[np.dtype] = []
    for name, s, t, c in zip(names, sizes, types, counts, strict=True):
        if t.upper() not in _PCD_TYPES or s not in ("1", "2", "4", "8") or not c.isdigit():
            raise PointCloudError(f"PCD field {name!r}: bad SIZE/TYPE/COUNT {s}/{t}/{c}")
        if t.upper() == "F" and s not in ("4", "8"):
            raise PointCloudError(f"PCD field {name!r}: float of size {s} is not supported")
        base = np.dtype("<" + _PCD_TYPES[t.upper()] + s)
        dtypes.append(base if c == "1" else np.dtype((base, (int(c),))))
    for axis in "xyz":
        if axis in names and dtypes[names.index(axis)].shape:
            raise PointCloudError(f"PCD field {axis!r} must have COUNT 1")
    try:
        if "POINTS" in header:
            n = int(header["POINTS"][0])
        else:
            n = int(header["WIDTH"][0]) * int(header.get("HEIGHT", ["1"])[0])
    except (KeyError, IndexError, ValueError):
        raise PointCloudError("PCD header: POINTS (or WIDTH and HEIGHT) missing or bad") from None
    if n < 0:
        raise PointCloudError(f"PCD header: negative number of points {n}")
    return names, dtypes, n


def _read_pcd(data: bytes) -> np.ndarray:
    lines, offset = _split_header(data, b"DATA", "PCD")
    header = _parse_pcd_header(lines)
    names, dtypes, n = _pcd_layout(header)
    for axis in "xyz":
        _index(names, axis, "PCD file")
    mode = (header.get("DATA") or [""])[0].lower()
    if mode == "ascii":
        ncols = [int(np.prod(d.shape, dtype=int)) for d in dtypes]
        rows = [ln for ln in data[offset:].split(b"\n") if ln.strip()]
        if len(rows) < n:
            raise PointCloudError(f"PCD data truncated: {n} points declared, {len(rows)} lines")
        table = _ascii_table(rows[:n], sum(ncols), "PCD")
        col = np.cumsum([0, *ncols])
        idx = [int(col[names.index(a)]) for a in "xyz"]
        return np.ascontiguousarray(table[:, idx])
    dtype = np.dtype([(f"f{k}", d) for k, d in enumerate(dtypes)])
    if mode == "binary":
        need = n * dtype.itemsize
        if len(data) - offset < need:
            raise PointCloudError(
                f"PCD binary data truncated: need {need} bytes, file has {len(data) - offset}"
            )
        records = np.frombuffer(data, dtype=dtype, count=n, offset=offset)
        return _xyz(records, names, "PCD file")
    if mode == "binary_compressed":
        return _read_pcd_compressed(data[offset:], names, dtypes, n)
    raise PointCloudError(f"unsupported PCD DATA mode {mode!r}")


def _read_pcd_compressed(
    body: bytes, names: list[str], dtypes: list[np.dtype], n: int
) -> np.ndarray:
    """binary_compressed: u32 compressed size, u32 raw size, then LZF of column-wise fields."""
    if len(body) < 8:
        raise PointCloudError("PCD binary_compressed data truncated (no size words)")
    csize, rsize = (int(v) for v in np.frombuffer(body, dtype="<u4", count=2))
    expected = n * sum(d.itemsize for d in dtypes)
    if rsize != expected:
        raise PointCloudError(
            f"PCD binary_compressed: raw size {rsize} does not match {n} points ({expected} bytes)"
        )
    if len(body) - 8 < csize:
        raise PointCloudError(
            f"PCD binary_compressed data truncated: need {csize} bytes, have {len(body) - 8}"
        )
    raw = lzf_decompress(body[8 : 8 + csize], rsize)
    out = np.empty((n, 3), dtype=np.float64)
    start = 0
    for name, d in zip(names, dtypes, strict=True):
        if name in ("x", "y", "z"):
            out[:, "xyz".index(name)] = np.frombuffer(raw, dtype=d, count=n, offset=start)
        start += n * d.itemsize
    return out


def lzf_decompress(src: bytes, expected_size: int) -> bytes:
    """Decode an LZF stream (liblzf format) that must expand to exactly `expected_size` bytes.

    Control byte c < 32: a literal run of c + 1 bytes follows. Otherwise a back-reference of
    length (c >> 5) + 2 (a 7 in the top bits takes one more length byte) at distance
    ((c & 31) << 8 | next byte) + 1; it may overlap the bytes it produces.
    """
    out = bytearray()
    i, n = 0, len(src)
    while i < n:
        ctrl = src[i]
        i += 1
        if ctrl < 32:
            run = ctrl + 1
            if i + run > n:
                raise PointCloudError("LZF data corrupt: literal run past the end of the input")
            out += src[i : i + run]
            i += run
            continue
        length = ctrl >> 5
        if length == 7:
            if i >= n:
                raise PointCloudError("LZF data corrupt: truncated back-reference")
            length += src[i]
            i += 1
        if i >= n:
            raise PointCloudError("LZF data corrupt: truncated back-reference")
        length += 2
        ref = len(out) - ((ctrl & 0x1F) << 8) - src[i] - 1
        i += 1
        if ref < 0:
            raise PointCloudError("LZF data corrupt: back-reference before the start")
        dist = len(out) - ref
        if dist >= length:
            out += out[ref : ref + length]
        else:  # overlapping copy: the last `dist` bytes repeat
            pattern = bytes(out[ref:])
            out += (pattern * (length // dist + 1))[:length]
        if len(out) > expected_size:
            break
    if len(out) != expected_size:
        raise PointCloudError(
            f"LZF data corrupt: decoded {len(out)} bytes, header says {expected_size}"
        )
    return bytes(out)


# ---------------------------------------------------------------- writers


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PointCloudError(f"points must have shape (M, 3), got {pts.shape}")
    return np.ascontiguousarray(pts)


def write_ply(path: Path, points: np.ndarray, binary: bool = True) -> None:
    """Write (M, 3) points (metres) as PLY: binary little-endian doubles or ASCII (%.17g)."""
    pts = _as_points(points)
    fmt = "binary_little_endian" if binary else "ascii"
    header = (
        f"ply\nformat {fmt} 1.0\ncomment corridor-gcs point cloud\n"
        f"element vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\n"
        "end_header\n"
    ).encode("ascii")
    body = pts.astype("<f8").tobytes() if binary else _ascii_rows(pts)
    Path(path).write_bytes(header + body)


def write_pcd(path: Path, points: np.ndarray, data: str = "ascii") -> None:
    """Write (M, 3) points (metres) as PCD v0.7 with `DATA ascii` or `DATA binary` (F8 x y z)."""
    if data not in ("ascii", "binary"):
        raise PointCloudError(f"write_pcd: data must be 'ascii' or 'binary', got {data!r}")
    pts = _as_points(points)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
        f"SIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(pts)}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA {data}\n"
    ).encode("ascii")
    body = pts.astype("<f8").tobytes() if data == "binary" else _ascii_rows(pts)
    Path(path).write_bytes(header + body)


def _ascii_rows(pts: np.ndarray) -> bytes:
    return "".join(f"{x!r} {y!r} {z!r}\n" for x, y, z in pts.tolist()).encode("ascii")


# ---------------------------------------------------------------- sampling check

SPACING_QUANTILE = 0.9
"""Quantile of the nearest-neighbour distances taken as a cloud's sample spacing."""


def sample_spacing_m(points_m: np.ndarray) -> float:
    """The cloud's sample spacing, metres: the SPACING_QUANTILE quantile of each point's
    distance to its nearest other point (0 for fewer than two distinct points)."""
    from scipy.spatial import cKDTree

    pts = np.unique(np.asarray(points_m, dtype=np.float64).reshape(-1, 3), axis=0)
    if len(pts) < 2:
        return 0.0
    d, _ = cKDTree(pts).query(pts, k=2)
    return float(np.quantile(d[:, 1], SPACING_QUANTILE))


def sampling_warnings(points_m: np.ndarray, point_spacing_m: float,
                      radius_m: float) -> tuple[str, ...]:
    """Warnings for a cloud whose samples are too sparse to stand for solid surfaces.

    A vehicle of `radius_m` (the smallest of the fleet) keeps radius_m from every sample, so
    where samples are more than 2·radius_m apart it fits between them, into or through a solid
    that the cloud only outlines. With a declared `point_spacing_m` every sample is inflated by
    it too; the warning then fires only when the samples are farther apart than
    2·(radius_m + point_spacing_m), i.e. the declaration cannot hold.
    """
    if len(points_m) < 2:
        return ()
    spacing = sample_spacing_m(points_m)
    reach = radius_m + point_spacing_m
    if spacing <= 2.0 * reach:
        return ()
    seen = (f"map.point_cloud: samples are {spacing:.3g} m apart ({SPACING_QUANTILE:.0%} of "
            f"nearest-neighbour distances)")
    if point_spacing_m > 0:
        return (f"{seen}, more than 2·(radius_m + point_spacing_m) = {2 * reach:.3g} m: the "
                f"declared point_spacing_m {point_spacing_m:g} m cannot hold, and a vehicle "
                f"may pass between samples",)
    return (f"{seen}, coarser than 2·radius_m = {2 * radius_m:.3g} m: the plan keeps radius_m "
            f"from every sample, not from the surfaces between them, and may cross a solid "
            f"that the cloud only outlines; declare map.point_cloud.point_spacing_m (every "
            f"surface point within that distance of a sample) to plan around the surfaces",)
