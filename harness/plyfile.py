"""The PLY reader of :mod:`harness.meshfiles`: ASCII and binary (either endianness), any
element and property layout, polygons of mixed sizes; only ``vertex`` (``x``, ``y``,
``z``) and ``face`` (its vertex index list) are used."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.errors import HarnessError
from harness.meshfiles import RawMesh, parse_int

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
            count = parse_int(path, f"header line {lineno}", t[2])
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


def read_ply(path: Path, data: bytes) -> RawMesh:
    """Read a PLY file's ``data`` (ASCII or binary, any element and property layout)."""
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
        n = el.count
        if all(p[2] is None for p in el.props):
            k = len(el.props)
            block = self._take(n * k, el).reshape(n, k)
            return {p[0]: block[:, j] for j, p in enumerate(el.props)}
        out = self._uniform(el)
        return out if out is not None else self._records(el)

    def _uniform(self, el: _Element) -> dict | None:
        """The element read as one block if every list is as long as in the first record."""
        vals, n = self.values, el.count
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
        return None

    def _records(self, el: _Element) -> dict:
        """The element read record by record (lists of varying length)."""
        out_lists: dict[str, tuple[list, list]] = {
            q[0]: ([], []) for q in el.props if q[2] is not None
        }
        scalars: dict[str, list] = {q[0]: [] for q in el.props if q[2] is None}
        for _ in range(el.count):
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
