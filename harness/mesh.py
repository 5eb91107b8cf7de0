"""Triangle meshes as flat float64/int64 arrays, loaded without trimesh's processing.

A :class:`Mesh` always holds *normalised* coordinates: centred on the vertex
centroid and scaled so the farthest vertex lies at distance 0.5, so the model
fits the unit box in every orientation (a rotation-invariant normalisation, so
clustering costs and ray offsets do not depend on how the model is turned).
``vertices * scale + offset`` gives back the model's own units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from harness.errors import HarnessError

log = logging.getLogger(__name__)

FORMATS = (".ply", ".obj", ".stl", ".off")


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in normalised coordinates.

    Attributes
    ----------
    vertices : (V, 3) float64
        Normalised coordinates.
    faces : (F, 3) int64
        Vertex indices, counter-clockwise seen from the front.
    name : str
        Model name (file stem for loaded meshes).
    source_face : (F,) int64
        Index of the input polygon each triangle came from (identity for triangle input).
    scale : float
        Model units per normalised unit.
    offset : (3,) float64
        Model-space position of the normalised origin.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    source_face: np.ndarray | None = None
    scale: float = 1.0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner coordinates."""
        return self.vertices[self.faces]

    @cached_property
    def area_normals(self) -> np.ndarray:
        """(F, 3) float64 area-weighted normals a_i = A_i n_i."""
        t = self.triangles
        return 0.5 * np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    @cached_property
    def areas(self) -> np.ndarray:
        """(F,) float64 face areas."""
        return np.linalg.norm(self.area_normals, axis=1)

    @cached_property
    def normals(self) -> np.ndarray:
        """(F, 3) float64 unit normals; zero for degenerate faces."""
        a = self.areas
        out = np.zeros_like(self.area_normals)
        ok = a > 0
        out[ok] = self.area_normals[ok] / a[ok, None]
        return out

    @cached_property
    def centroids(self) -> np.ndarray:
        """(F, 3) float64 face centres."""
        return self.triangles.mean(axis=1)

    def to_model_units(self, points: np.ndarray) -> np.ndarray:
        """Map normalised points (..., 3) back to the model's own units."""
        return points * self.scale + self.offset


def from_arrays(
    vertices: np.ndarray,
    faces: np.ndarray,
    name: str = "mesh",
    source_face: np.ndarray | None = None,
    normalise: bool = True,
) -> Mesh:
    """Validate raw arrays and build a :class:`Mesh`.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    name : str
        Used in error messages.
    source_face : (F,) int, optional
        Input polygon of each triangle.
    normalise : bool
        Centre and scale to the unit box (see module docstring).

    Raises
    ------
    HarnessError
        Empty mesh, non-finite coordinates, faces indexing missing vertices.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise HarnessError(f"{name}: vertices must be a (V, 3) array, got shape {v.shape}")
    if f.size == 0 or len(v) == 0:
        raise HarnessError(f"{name}: empty mesh (no faces)")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise HarnessError(
            f"{name}: faces must be an (F, 3) integer array, got {f.dtype} {f.shape}"
        )
    f = f.astype(np.int64)
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v)).any(axis=1).sum())
        raise HarnessError(f"{name}: {bad} vertices have NaN or infinite coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise HarnessError(
            f"{name}: faces index vertices outside 0..{len(v) - 1} (min {f.min()}, max {f.max()})"
        )
    if source_face is None:
        source_face = np.arange(len(f), dtype=np.int64)
    scale, offset = 1.0, np.zeros(3)
    if normalise:
        used = v[np.unique(f)]
        offset = used.mean(axis=0)
        radius = float(np.linalg.norm(used - offset, axis=1).max())
        scale = 2.0 * radius if radius > 0 else 1.0
        v = (v - offset) / scale
    return Mesh(
        vertices=np.ascontiguousarray(v),
        faces=np.ascontiguousarray(f),
        name=name,
        source_face=np.asarray(source_face, dtype=np.int64),
        scale=scale,
        offset=offset,
    )


def load_mesh(path: str | Path, normalise: bool = True) -> Mesh:
    """Load a PLY, OBJ, STL or OFF file without merging vertices or dropping faces.

    Polygons are fan-triangulated; ``source_face`` maps each triangle to its polygon.

    Raises
    ------
    HarnessError
        Missing or unreadable file, unknown format, or invalid content.
    """
    import trimesh

    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise HarnessError(f"{p}: unknown mesh format {p.suffix!r} (expected one of {FORMATS})")
    if not p.is_file():
        raise HarnessError(f"{p}: no such file")
    try:
        loaded = trimesh.load(p, process=False, force="mesh", maintain_order=True)
    except Exception as exc:  # trimesh raises many types for broken files
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise HarnessError(f"{p}: cannot read mesh ({msg})") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))))
    source = None
    polygons = _read_polygons(p)
    if polygons is not None and any(len(poly) != 3 for poly in polygons):
        # trimesh triangulates polygons itself and, for PLY and OFF, reorders the
        # faces; rebuild from the file's own polygon list to keep face ids.
        faces, source = triangulate(polygons)
    if faces.size == 0:
        raise HarnessError(f"{p}: empty mesh (no faces)")
    return from_arrays(vertices, faces, name=p.stem, source_face=source, normalise=normalise)


def _read_polygons(path: Path) -> list[np.ndarray] | None:
    """The file's face list as written (any polygon size), for OBJ, OFF and PLY; else None."""
    suffix = path.suffix.lower()
    if suffix == ".obj":
        polys, n_vertices = [], 0
        for line in path.read_text(errors="replace").splitlines():
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                n_vertices += 1
            elif parts[0] == "f":
                idx = np.array([int(t.split("/")[0]) for t in parts[1:]], dtype=np.int64)
                polys.append(np.where(idx < 0, n_vertices + idx, idx - 1))
        return polys
    if suffix == ".off":
        tokens = [
            line.split("#")[0].split() for line in path.read_text(errors="replace").splitlines()
        ]
        rows = [t for t in tokens if t]
        header = rows[0][1:] if rows[0][0].upper().endswith("OFF") and len(rows[0]) > 1 else None
        if header is None:
            header, rows = rows[1], rows[1:]
        n_v, n_f = int(header[0]), int(header[1])
        faces = rows[1 + n_v : 1 + n_v + n_f]
        return [np.array(r[1 : 1 + int(r[0])], dtype=np.int64) for r in faces]
    if suffix == ".ply":
        from trimesh.exchange import ply

        with open(path, "rb") as fh:
            elements, is_ascii, _ = ply._parse_header(fh)
            if "face" not in elements:
                return None
            (ply._ply_ascii if is_ascii else ply._ply_binary)(elements, fh)
        data = elements["face"]["data"]
        if isinstance(data, np.ndarray) and data.dtype.names:  # binary, one polygon size
            lists = data[data.dtype.names[0]]
            lists = lists[lists.dtype.names[-1]] if lists.dtype.names else lists
            return list(np.asarray(lists, dtype=np.int64).reshape(len(data), -1))
        key = "vertex_indices" if "vertex_indices" in data else next(iter(data))
        return [np.asarray(x, dtype=np.int64) for x in data[key]]
    return None


def triangulate(polygons) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons (a list of index arrays, any sizes >= 3, or a (P, k) array).

    Returns (F, 3) int64 triangles in polygon order and (F,) int64 polygon ids.
    """
    tris, source = [], []
    for i, poly in enumerate(polygons):
        poly = np.asarray(poly, dtype=np.int64)
        for j in range(1, len(poly) - 1):
            tris.append((poly[0], poly[j], poly[j + 1]))
            source.append(i)
    return np.array(tris, dtype=np.int64).reshape(-1, 3), np.array(source, dtype=np.int64)


@dataclass(frozen=True)
class MeshReport:
    """Counts of mesh conditions that are handled rather than rejected."""

    faces: int
    vertices: int
    degenerate_faces: int
    duplicate_faces: int
    boundary_edges: int
    nonmanifold_edges: int
    inconsistent_edges: int
    components: int

    def warnings(self) -> list[str]:
        """One line per condition present, saying how it is handled."""
        out = []
        if self.degenerate_faces:
            out.append(
                f"{self.degenerate_faces} zero-area faces: kept (they add no area and no normal)"
            )
        if self.duplicate_faces:
            out.append(f"{self.duplicate_faces} duplicate faces: kept as separate faces")
        if self.nonmanifold_edges:
            out.append(
                f"{self.nonmanifold_edges} non-manifold edges (>2 faces): "
                "no cluster merges across them"
            )
        if self.inconsistent_edges:
            out.append(
                f"{self.inconsistent_edges} edges with inconsistent winding: faces kept as wound"
            )
        if self.components > 1:
            out.append(
                f"{self.components} connected components: clustered separately, "
                "roots joined smallest-area first (see harness.hierarchy, Forests)"
            )
        return out


def edge_table(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct undirected edges and, for each half-edge, which edge it is.

    Parameters
    ----------
    faces : (F, 3) int

    Returns
    -------
    edges : (E, 2) int64
        Sorted vertex pairs, one row per distinct edge.
    half_edge : (F, 3) int64
        ``half_edge[f, k]`` is the edge from corner k to corner k+1 of face f.
    valence : (E,) int64
        Number of faces around each edge.
    """
    f = np.asarray(faces, dtype=np.int64)
    half = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    half = np.sort(half, axis=1)
    # One int64 key per vertex pair: a 1-D unique is ~15x faster than unique(axis=0), same order.
    n = np.int64(half.max()) + 1 if len(half) else np.int64(1)
    keys, inv, valence = np.unique(
        half[:, 0] * n + half[:, 1], return_inverse=True, return_counts=True
    )
    edges = np.stack([keys // n, keys % n], axis=1).reshape(-1, 2)
    return edges, inv.reshape(-1, 3), valence


def dual_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face pairs across every edge shared by exactly two faces.

    Returns
    -------
    pairs : (M, 2) int64
        The two faces of each manifold edge, smaller id first, sorted by edge.
    edge_vertices : (M, 2) int64
        The shared edge's vertices.
    """
    edges, half_edge, valence = edge_table(faces)
    inv = half_edge.ravel()
    face_id = np.repeat(np.arange(len(half_edge)), 3)
    keep = valence[inv] == 2
    inv, face_id = inv[keep], face_id[keep]
    order = np.lexsort((face_id, inv))
    pairs = face_id[order].reshape(-1, 2)
    return pairs, edges[inv[order][::2]]


def check_mesh(mesh: Mesh) -> MeshReport:
    """Count degenerate and duplicate faces, edge valences, winding and components."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    f = mesh.faces
    degenerate = int((mesh.areas <= 1e-14 * max(float(mesh.areas.max()), 1e-300)).sum())
    key = np.ascontiguousarray(np.sort(f, axis=1)).view(np.dtype((np.void, 24))).ravel()
    dup = len(f) - len(np.unique(key))
    half = np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)
    edges, half_edge, counts = edge_table(f)
    inv = half_edge.ravel()
    boundary = int((counts == 1).sum())
    nonmanifold = int((counts > 2).sum())
    # Consistent winding: the two half-edges of a manifold edge run in opposite directions.
    forward = (half[:, 0] < half[:, 1]).astype(np.int64)
    fwd_count = np.bincount(inv, weights=forward, minlength=len(edges))
    inconsistent = int(((counts == 2) & (fwd_count != 1)).sum())
    # Components through shared edges (manifold or not).
    face_id = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(inv, kind="stable")
    e_sorted, f_sorted = inv[order], face_id[order]
    same = e_sorted[1:] == e_sorted[:-1]
    a, b = f_sorted[:-1][same], f_sorted[1:][same]
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(len(f), len(f)))
    n_comp, _ = connected_components(graph, directed=False)
    return MeshReport(
        faces=len(f),
        vertices=len(mesh.vertices),
        degenerate_faces=degenerate,
        duplicate_faces=int(dup),
        boundary_edges=boundary,
        nonmanifold_edges=nonmanifold,
        inconsistent_edges=inconsistent,
        components=int(n_comp),
    )
