"""Mesh file readers: the file's own vertices, polygons and polygon order, nothing merged.

PLY (ASCII and binary, any element and property layout, polygons of mixed sizes),
OBJ (``v`` and ``f`` records; groups, materials and texture/normal indices are
ignored, so faces keep the file's shared vertices and order), OFF (and COFF/NOFF)
and STL (ASCII and binary) are read here; glTF/GLB through trimesh. STL and glTF
store the corners of each triangle (or primitive) separately, so their exactly
coincident vertices are welded (:func:`weld`); the other formats keep the
file's vertices as written.

Every problem is a one-line :class:`HarnessError` naming the file (and the line
or element where that helps).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.errors import HarnessError

FORMATS = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")
#: Formats whose coincident vertices are welded (each triangle or primitive has its own).
WELDED = (".stl", ".glb", ".gltf")


@dataclass(frozen=True)
class RawMesh:
    """A file's content: vertices and polygons as a CSR list.

    Attributes
    ----------
    vertices : (V, 3) float64
    counts : (P,) int64
        Corners of each polygon, in file order.
    indices : (sum(counts),) int64
        Zero-based vertex indices, polygons concatenated.
    welded : int
        Vertices merged into an exactly coincident earlier one.
    """

    vertices: np.ndarray
    counts: np.ndarray
    indices: np.ndarray
    welded: int = 0


def read_mesh_file(path: Path) -> RawMesh:
    """Read one mesh file (module docstring) by its suffix, checking that its content fits."""
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise HarnessError(f"{path}: unknown mesh format {suffix!r} (expected one of {FORMATS})")
    if path.is_dir():
        raise HarnessError(f"{path}: is a folder, not a mesh file")
    if not path.is_file():
        raise HarnessError(f"{path}: no such file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise HarnessError(f"{path}: cannot read ({exc.strerror or exc})") from None
    data = data.removeprefix(b"\xef\xbb\xbf")  # a UTF-8 byte-order mark
    if not data.strip():
        raise HarnessError(f"{path}: empty file")
    _check_magic(path, suffix, data)
    if suffix == ".ply":
        raw = _read_ply(path, data)
    elif suffix == ".obj":
        raw = _read_obj(path, _text(path, data))
    elif suffix == ".off":
        raw = _read_off(path, _text(path, data))
    elif suffix == ".stl":
        raw = _read_stl(path, data)
    else:
        raw = _read_gltf(path)
    if len(raw.counts) and raw.counts.min() < 3:
        k = int(np.argmax(raw.counts < 3))
        raise HarnessError(f"{path}: face {k} has {raw.counts[k]} vertices (need at least 3)")
    if suffix in WELDED:
        v, idx, merged = weld(raw.vertices, raw.indices)
        raw = RawMesh(v, raw.counts, idx, merged)
    return raw


def _check_magic(path: Path, suffix: str, data: bytes) -> None:
    """Refuse a file whose first bytes say it is another format than its suffix."""
    head = data[:512].lstrip()
    kinds = {b"ply": ".ply", b"glTF": ".glb"}
    for magic, kind in kinds.items():
        if head.startswith(magic) and suffix != kind and not (kind == ".glb" and suffix == ".gltf"):
            raise HarnessError(f"{path}: the file is a {kind[1:].upper()} file, not {suffix[1:]}")
    if suffix in (".obj", ".off") and b"\0" in data[:4096]:
        raise HarnessError(f"{path}: binary data, not a text {suffix[1:].upper()} file")


def _text(path: Path, data: bytes) -> str:
    """The file as text: UTF-8 (a byte-order mark dropped), undecodable bytes replaced."""
    return data.decode("utf-8-sig", errors="replace")


def _number(path: Path, where: str, token: str) -> float:
    try:
        return float(token)
    except ValueError:
        raise HarnessError(f"{path}: {where}: {token!r} is not a number") from None


def _int(path: Path, where: str, token: str) -> int:
    try:
        return int(token)
    except ValueError:
        raise HarnessError(f"{path}: {where}: {token!r} is not an integer") from None


# ---- OBJ --------------------------------------------------------------------------------


def _read_obj(path: Path, text: str) -> RawMesh:
    verts: list[tuple[float, float, float]] = []
    counts: list[int] = []
    indices: list[int] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise HarnessError(f"{path}: line {lineno}: a vertex needs 3 coordinates")
            where = f"line {lineno}"
            verts.append(tuple(_number(path, where, t) for t in parts[1:4]))
        elif key == "f":
            if len(parts) < 4:
                raise HarnessError(f"{path}: line {lineno}: a face needs at least 3 vertices")
            for t in parts[1:]:
                i = _int(path, f"line {lineno}", t.split("/", 1)[0])
                if i == 0:
                    raise HarnessError(f"{path}: line {lineno}: vertex index 0 (OBJ counts from 1)")
                indices.append(len(verts) + i if i < 0 else i - 1)
            counts.append(len(parts) - 1)
    return RawMesh(
        np.array(verts, dtype=np.float64).reshape(-1, 3),
        np.array(counts, dtype=np.int64),
        np.array(indices, dtype=np.int64),
    )


# ---- OFF --------------------------------------------------------------------------------


def _read_off(path: Path, text: str) -> RawMesh:
    lines = [(n, ln.split("#", 1)[0].split()) for n, ln in enumerate(text.splitlines(), 1)]
    lines = [(n, t) for n, t in lines if t]
    if not lines:
        raise HarnessError(f"{path}: empty file (no OFF header)")
    first = lines[0][1]
    kw = first[0].upper()
    if not kw.endswith("OFF"):
        raise HarnessError(f"{path}: line {lines[0][0]}: expected an OFF header, got {first[0]!r}")
    if kw.lstrip("STCN") != "OFF":
        raise HarnessError(f"{path}: {first[0]} files are not supported (only 3-D OFF)")
    if "BINARY" in (t.upper() for t in first[1:]):
        raise HarnessError(f"{path}: binary OFF is not supported (write it as text)")
    rest = lines[1:]
    counts_line = first[1:]
    if not counts_line:
        if not rest:
            raise HarnessError(f"{path}: missing the vertex and face counts after OFF")
        (n_line, counts_line), rest = rest[0], rest[1:]
    else:
        n_line = lines[0][0]
    if len(counts_line) < 2:
        raise HarnessError(f"{path}: line {n_line}: need vertex and face counts")
    n_v = _int(path, f"line {n_line}", counts_line[0])
    n_f = _int(path, f"line {n_line}", counts_line[1])
    if n_v < 0 or n_f < 0:
        raise HarnessError(f"{path}: line {n_line}: negative counts {n_v}, {n_f}")
    if len(rest) < n_v + n_f:
        raise HarnessError(
            f"{path}: truncated: header promises {n_v} vertices and {n_f} faces, "
            f"file has {len(rest)} data lines"
        )
    verts = np.empty((n_v, 3))
    for k, (n, t) in enumerate(rest[:n_v]):
        if len(t) < 3:
            raise HarnessError(f"{path}: line {n}: a vertex needs 3 coordinates")
        verts[k] = [_number(path, f"line {n}", x) for x in t[:3]]
    counts, indices = [], []
    for n, t in rest[n_v : n_v + n_f]:
        c = _int(path, f"line {n}", t[0])
        if len(t) < 1 + c:
            raise HarnessError(f"{path}: line {n}: face lists {c} vertices, has {len(t) - 1}")
        counts.append(c)
        indices.extend(_int(path, f"line {n}", x) for x in t[1 : 1 + c])
    return RawMesh(verts, np.array(counts, dtype=np.int64), np.array(indices, dtype=np.int64))


# ---- STL --------------------------------------------------------------------------------


def _read_stl(path: Path, data: bytes) -> RawMesh:
    if len(data) >= 84:
        (n,) = struct.unpack("<I", data[80:84])
        if len(data) == 84 + 50 * n:
            rec = np.frombuffer(
                data, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
                count=n, offset=84,
            )  # fmt: skip
            v = rec["v"].reshape(-1, 3).astype(np.float64)
            return RawMesh(v, np.full(n, 3, np.int64), np.arange(3 * n, dtype=np.int64))
    if not data.lstrip()[:5].lower() == b"solid":
        n = struct.unpack("<I", data[80:84])[0] if len(data) >= 84 else 0
        raise HarnessError(
            f"{path}: not a valid STL file (binary STL of {n} triangles needs "
            f"{84 + 50 * n} bytes, the file has {len(data)})"
        )
    text = _text(path, data)
    verts, open_facets, corners = [], 0, 0
    for lineno, line in enumerate(text.splitlines(), 1):
        t = line.split()
        if not t:
            continue
        key = t[0].lower()
        if key == "vertex":
            if len(t) < 4:
                raise HarnessError(f"{path}: line {lineno}: a vertex needs 3 coordinates")
            verts.append([_number(path, f"line {lineno}", x) for x in t[1:4]])
            corners += 1
        elif key == "facet":
            open_facets += 1
            corners = 0
        elif key == "endfacet":
            if corners != 3:
                raise HarnessError(f"{path}: line {lineno}: a facet has {corners} vertices, not 3")
    if len(verts) % 3:
        raise HarnessError(f"{path}: truncated: {len(verts)} vertices is not whole triangles")
    v = np.array(verts, dtype=np.float64).reshape(-1, 3)
    n = len(v) // 3
    return RawMesh(v, np.full(n, 3, np.int64), np.arange(3 * n, dtype=np.int64))


def weld(vertices: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge exactly coincident vertices (bitwise equal coordinates, ±0 equal).

    Returns the distinct vertices in order of first use, the re-pointed indices and the
    number of vertices merged away.
    """
    v = np.asarray(vertices, dtype=np.float64) + 0.0  # -0.0 -> 0.0
    if len(v) == 0:
        return v.reshape(0, 3), indices, 0
    _, first, inv = np.unique(v, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # distinct vertices by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    new_v = v[first[order]]
    new_idx = rank[inv.ravel()][indices] if len(indices) else indices
    return new_v, new_idx, len(v) - len(new_v)


# ---- glTF -------------------------------------------------------------------------------


def _read_gltf(path: Path) -> RawMesh:
    import trimesh

    try:
        loaded = trimesh.load(path, process=False, force="mesh", maintain_order=True)
    except Exception as exc:  # trimesh raises many types for broken files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise HarnessError(f"{path}: cannot read glTF ({msg})") from None
    v = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    return RawMesh(v.reshape(-1, 3), np.full(len(f), 3, np.int64), f.ravel())


# ---- PLY --------------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


@dataclass
class _Element:
    name: str
    count: int
    props: list[tuple[str, str, str | None]]  # (name, value type, list count type or None)


def _ply_header(path: Path, data: bytes) -> tuple[list[_Element], str, int]:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise HarnessError(f"{path}: not a PLY file (missing 'ply' or 'end_header')")
    body = data.find(b"\n", end)
    start = len(data) if body < 0 else body + 1
    fmt, elements = None, []
    for lineno, line in enumerate(data[:end].decode("ascii", "replace").splitlines()[1:], 2):
        t = line.split()
        if not t or t[0] in ("comment", "obj_info"):
            continue
        where = f"{path}: header line {lineno}"
        if t[0] == "format" and len(t) >= 2:
            fmt = t[1]
        elif t[0] == "element" and len(t) == 3:
            count = _int(path, f"header line {lineno}", t[2])
            if count < 0:
                raise HarnessError(f"{where}: negative element count {count}")
            elements.append(_Element(t[1], count, []))
        elif t[0] == "property" and elements:
            if len(t) == 5 and t[1] == "list" and t[2] in _PLY_TYPES and t[3] in _PLY_TYPES:
                elements[-1].props.append((t[4], _PLY_TYPES[t[3]], _PLY_TYPES[t[2]]))
            elif len(t) == 3 and t[1] in _PLY_TYPES:
                elements[-1].props.append((t[2], _PLY_TYPES[t[1]], None))
            else:
                raise HarnessError(f"{where}: cannot read property {' '.join(t[1:])!r}")
        else:
            raise HarnessError(f"{where}: unexpected {line.strip()!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise HarnessError(f"{path}: unknown PLY format {fmt!r}")
    return elements, fmt, start


def _read_ply(path: Path, data: bytes) -> RawMesh:
    elements, fmt, start = _ply_header(path, data)
    names = [e.name for e in elements]
    if "vertex" not in names:
        raise HarnessError(f"{path}: no 'element vertex' in the PLY header")
    reader = _PlyAscii(path, data[start:]) if fmt == "ascii" else None
    endian = ">" if fmt == "binary_big_endian" else "<"
    pos = start
    vertices, counts, indices = None, np.zeros(0, np.int64), np.zeros(0, np.int64)
    for el in elements:
        if reader is not None:
            cols = reader.element(el)
        else:
            cols, pos = _ply_binary_element(path, data, pos, el, endian)
        if el.name == "vertex":
            missing = [a for a in "xyz" if a not in cols]
            if missing:
                raise HarnessError(f"{path}: vertex element has no {missing[0]!r} property")
            vertices = np.stack([np.asarray(cols[a], np.float64) for a in "xyz"], axis=1)
        elif el.name == "face":
            lists = [p for p in el.props if p[2] is not None]
            named = [p for p in lists if p[0] in ("vertex_indices", "vertex_index")]
            if not (named or lists):
                raise HarnessError(f"{path}: face element has no vertex index list")
            counts, indices = cols[(named or lists)[0][0]]
    if vertices is None:
        raise HarnessError(f"{path}: no vertices")
    return RawMesh(vertices.reshape(-1, 3), counts.astype(np.int64), indices.astype(np.int64))


class _PlyAscii:
    """Token stream of an ASCII PLY body as float64 values."""

    def __init__(self, path: Path, body: bytes) -> None:
        self.path = path
        tokens = body.split()
        try:
            self.values = np.array(tokens, dtype=np.float64) if tokens else np.zeros(0)
        except ValueError:
            bad = next(t for t in tokens if not _is_number(t))
            raise HarnessError(
                f"{path}: {bad.decode(errors='replace')!r} is not a number"
            ) from None
        self.pos = 0

    def element(self, el: _Element) -> dict:
        """Read ``el.count`` records: scalar columns, and (counts, flat values) per list."""
        vals, n = self.values, el.count
        if all(p[2] is None for p in el.props):
            k = len(el.props)
            block = self._take(n * k, el).reshape(n, k)
            return {p[0]: block[:, j] for j, p in enumerate(el.props)}
        # fast path: every list as long as in the first record
        widths, p = [], self.pos
        for prop in el.props:
            if prop[2] is None:
                widths.append(1)
                p += 1
            else:
                c = vals[p] if p < len(vals) else -1.0
                if not (np.isfinite(c) and c >= 0 and c == int(c)):
                    widths = None
                    break
                widths.append(1 + int(c))
                p += 1 + int(c)
        stride = sum(widths) if widths else 0
        block = vals[self.pos : self.pos + n * stride]
        if widths and len(block) == n * stride:
            block = block.reshape(n, stride)
            offsets = np.cumsum([0, *widths[:-1]])
            ok = all(
                prop[2] is None or (block[:, o] == w - 1).all()
                for prop, o, w in zip(el.props, offsets, widths, strict=True)
            )
            if ok:
                self.pos += n * stride
                out = {}
                for prop, o, w in zip(el.props, offsets, widths, strict=True):
                    if prop[2] is None:
                        out[prop[0]] = block[:, o]
                    else:
                        flat = _as_index(self.path, block[:, o + 1 : o + w].ravel())
                        out[prop[0]] = (np.full(n, w - 1, np.int64), flat)
                return out
        out_lists: dict[str, tuple[list, list]] = {
            q[0]: ([], []) for q in el.props if q[2] is not None
        }
        scalars: dict[str, list] = {q[0]: [] for q in el.props if q[2] is None}
        for _ in range(n):
            for prop in el.props:
                if prop[2] is None:
                    scalars[prop[0]].append(self._take(1, el)[0])
                else:
                    c = self._take(1, el)[0]
                    if not np.isfinite(c) or c < 0 or c != int(c):
                        raise HarnessError(f"{self.path}: {el.name}: bad list length {c}")
                    cs, flat = out_lists[prop[0]]
                    cs.append(int(c))
                    flat.append(self._take(int(c), el))
        out = {k: np.array(v) for k, v in scalars.items()}
        for k, (cs, flat) in out_lists.items():
            joined = np.concatenate(flat) if flat else np.zeros(0)
            out[k] = (np.array(cs, np.int64), _as_index(self.path, joined))
        return out

    def _take(self, k: int, el: _Element) -> np.ndarray:
        if self.pos + k > len(self.values):
            self._truncated(el)
        out = self.values[self.pos : self.pos + k]
        self.pos += k
        return out

    def _truncated(self, el: _Element):
        raise HarnessError(f"{self.path}: truncated in element {el.name!r} ({el.count} promised)")


def _is_number(token: bytes) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _as_index(path: Path, values: np.ndarray) -> np.ndarray:
    if len(values) and not (values == np.round(values)).all():
        raise HarnessError(f"{path}: a face index is not an integer")
    return values.astype(np.int64)


def _ply_binary_element(
    path: Path, data: bytes, pos: int, el: _Element, endian: str
) -> tuple[dict, int]:
    """Read one binary element starting at byte ``pos``; returns its columns and the end."""
    n = el.count
    if all(p[2] is None for p in el.props):
        dt = np.dtype([(f"p{j}", endian + p[1]) for j, p in enumerate(el.props)])
        if pos + n * dt.itemsize > len(data):
            raise HarnessError(f"{path}: truncated in element {el.name!r} ({n} promised)")
        rec = np.frombuffer(data, dtype=dt, count=n, offset=pos)
        return {p[0]: rec[f"p{j}"] for j, p in enumerate(el.props)}, pos + n * dt.itemsize
    # fast path: every list as long as in the first record
    fields, p = [], pos
    for j, prop in enumerate(el.props):
        if prop[2] is None:
            fields.append((f"p{j}", endian + prop[1]))
            p += np.dtype(prop[1]).itemsize
        else:
            ct = np.dtype(endian + prop[2])
            if p + ct.itemsize > len(data):
                raise HarnessError(f"{path}: truncated in element {el.name!r} ({n} promised)")
            c = int(np.frombuffer(data, ct, 1, p)[0])
            fields += [(f"c{j}", ct.str), (f"p{j}", endian + prop[1], (max(c, 0),))]
            p += ct.itemsize + max(c, 0) * np.dtype(prop[1]).itemsize
    dt = np.dtype(fields)
    if n and pos + n * dt.itemsize <= len(data):
        rec = np.frombuffer(data, dtype=dt, count=n, offset=pos)
        lists = [j for j, prop in enumerate(el.props) if prop[2] is not None]
        if all((rec[f"c{j}"] == rec.dtype[f"p{j}"].shape[0]).all() for j in lists):
            out = {}
            for j, prop in enumerate(el.props):
                if prop[2] is None:
                    out[prop[0]] = rec[f"p{j}"]
                else:
                    c = rec.dtype[f"p{j}"].shape[0]
                    out[prop[0]] = (np.full(n, c, np.int64), rec[f"p{j}"].reshape(-1))
            return out, pos + n * dt.itemsize
    return _ply_binary_slow(path, data, pos, el, endian)


def _ply_binary_slow(path, data, pos, el, endian):
    """Record by record (lists of varying length)."""
    scalars = {p[0]: [] for p in el.props if p[2] is None}
    lists = {p[0]: ([], []) for p in el.props if p[2] is not None}
    for _ in range(el.count):
        for prop in el.props:
            if prop[2] is None:
                dt = np.dtype(endian + prop[1])
                if pos + dt.itemsize > len(data):
                    raise HarnessError(f"{path}: truncated in element {el.name!r}")
                scalars[prop[0]].append(np.frombuffer(data, dt, 1, pos)[0])
                pos += dt.itemsize
            else:
                ct, vt = np.dtype(endian + prop[2]), np.dtype(endian + prop[1])
                if pos + ct.itemsize > len(data):
                    raise HarnessError(f"{path}: truncated in element {el.name!r}")
                c = int(np.frombuffer(data, ct, 1, pos)[0])
                pos += ct.itemsize
                if c < 0 or pos + c * vt.itemsize > len(data):
                    raise HarnessError(f"{path}: truncated or bad list in element {el.name!r}")
                cs, flat = lists[prop[0]]
                cs.append(c)
                flat.append(np.frombuffer(data, vt, c, pos))
                pos += c * vt.itemsize
    out = {k: np.array(v) for k, v in scalars.items()}
    for k, (cs, flat) in lists.items():
        joined = np.concatenate(flat) if flat else np.zeros(0, np.int64)
        out[k] = (np.array(cs, np.int64), joined)
    return out, pos
