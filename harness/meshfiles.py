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
        from harness.plyfile import read_ply

        raw = read_ply(path, data)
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


def parse_int(path: Path, where: str, token: str) -> int:
    """``int(token)``, or a one-line error naming the file and ``where``."""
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
                i = parse_int(path, f"line {lineno}", t.split("/", 1)[0])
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


def _off_header(path: Path, lines: list[tuple[int, list[str]]]) -> tuple[int, int, list]:
    """The vertex and face counts of an OFF file, and its data lines after them."""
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
    n_v = parse_int(path, f"line {n_line}", counts_line[0])
    n_f = parse_int(path, f"line {n_line}", counts_line[1])
    if n_v < 0 or n_f < 0:
        raise HarnessError(f"{path}: line {n_line}: negative counts {n_v}, {n_f}")
    if len(rest) < n_v + n_f:
        raise HarnessError(
            f"{path}: truncated: header promises {n_v} vertices and {n_f} faces, "
            f"file has {len(rest)} data lines"
        )
    return n_v, n_f, rest


def _read_off(path: Path, text: str) -> RawMesh:
    lines = [(n, ln.split("#", 1)[0].split()) for n, ln in enumerate(text.splitlines(), 1)]
    n_v, n_f, rest = _off_header(path, [(n, t) for n, t in lines if t])
    verts = np.empty((n_v, 3))
    for k, (n, t) in enumerate(rest[:n_v]):
        if len(t) < 3:
            raise HarnessError(f"{path}: line {n}: a vertex needs 3 coordinates")
        verts[k] = [_number(path, f"line {n}", x) for x in t[:3]]
    counts, indices = [], []
    for n, t in rest[n_v : n_v + n_f]:
        c = parse_int(path, f"line {n}", t[0])
        if len(t) < 1 + c:
            raise HarnessError(f"{path}: line {n}: face lists {c} vertices, has {len(t) - 1}")
        counts.append(c)
        indices.extend(parse_int(path, f"line {n}", x) for x in t[1 : 1 + c])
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
