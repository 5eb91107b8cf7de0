"""Triangle meshes as flat float64/int64 arrays, loaded without trimesh's processing.

A :class:`Mesh` always holds *normalised* coordinates: centred on the vertex
centroid and scaled so the farthest vertex lies at distance 0.5, so the model
fits the unit box in every orientation (a rotation-invariant normalisation, so
clustering costs and ray offsets do not depend on how the model is turned).
``vertices * scale + offset`` gives back the model's own units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numba
import numpy as np

from harness.errors import HarnessError
from harness.meshfiles import FORMATS  # noqa: F401  (re-exported: the readable formats)

log = logging.getLogger(__name__)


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
    welded : int
        Vertices of the file merged into an exactly coincident one (STL, glTF).
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"
    source_face: np.ndarray | None = None
    scale: float = 1.0
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    welded: int = 0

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
        v, scale, offset = _normalise(v, f, name)
    if not (_areas(v[f]) > 0).any():
        raise HarnessError(f"{name}: all {len(f)} faces have zero area")
    return Mesh(
        vertices=np.ascontiguousarray(v),
        faces=np.ascontiguousarray(f),
        name=name,
        source_face=np.asarray(source_face, dtype=np.int64),
        scale=scale,
        offset=offset,
    )


def _areas(t: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def _normalise(v: np.ndarray, f: np.ndarray, name: str) -> tuple[np.ndarray, float, np.ndarray]:
    """Centre on the used vertices' centroid, farthest vertex at 0.5 (module docstring).

    The coordinates are first scaled by a power of two (exact) so that no square
    overflows or underflows, whatever the model's units (1e-200 or 1e200); the
    centroid is an exactly rounded sum (``math.fsum``), so it does not depend on
    the vertex order either.
    """
    import math

    used_mask = np.zeros(len(v), bool)  # the used vertices in index order, as np.unique gives
    used_mask[f.ravel()] = True
    used = v[used_mask]
    big = float(np.abs(used).max())
    if big == 0.0:
        raise HarnessError(f"{name}: all vertices are at the origin (zero-size model)")
    k = math.frexp(big)[1]
    pre = np.ldexp(used, -k)  # |pre| < 1, exact for normal numbers
    centre = np.array([math.fsum(pre[:, j]) for j in range(3)]) / len(pre)
    radius = float(np.linalg.norm(pre - centre, axis=1).max())
    if radius == 0.0:
        raise HarnessError(f"{name}: all faces' vertices coincide (zero-size model)")
    scale = math.ldexp(2.0 * radius, k)
    if not math.isfinite(scale):
        raise HarnessError(f"{name}: coordinates too large to normalise (up to {big:.3g})")
    out = (np.ldexp(v, -k) - centre) / (2.0 * radius)
    return out, scale, np.ldexp(centre, k)


def load_mesh(path: str | Path, normalise: bool = True) -> Mesh:
    """Load a mesh file (:data:`FORMATS`) with the file's own vertices and polygon order.

    Polygons are fan-triangulated; ``source_face`` maps each triangle to its polygon.
    STL and glTF files have their exactly coincident vertices welded
    (:mod:`harness.meshfiles`); ``Mesh.welded`` says how many.

    Raises
    ------
    HarnessError
        Missing or unreadable file, unknown format, or invalid content.
    """
    from harness.meshfiles import read_mesh_file

    p = Path(path)
    raw = read_mesh_file(p)
    if len(raw.counts) == 0:
        raise HarnessError(f"{p}: empty mesh (no faces)")
    if raw.welded:
        log.info("%s: welded %d exactly coincident vertices", p, raw.welded)
    faces, source = triangulate_csr(raw.counts, raw.indices)
    try:
        mesh = from_arrays(
            raw.vertices, faces, name=p.stem, source_face=source, normalise=normalise
        )
    except HarnessError as exc:  # name the file, not just its stem
        raise HarnessError(f"{p}: {str(exc).removeprefix(f'{p.stem}: ')}") from None
    return replace(mesh, welded=raw.welded)


def triangulate(polygons) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons (a list of index arrays, any sizes >= 3, or a (P, k) array).

    Returns (F, 3) int64 triangles in polygon order and (F,) int64 polygon ids.
    """
    polys = [np.asarray(p, dtype=np.int64).ravel() for p in polygons]
    counts = np.array([len(p) for p in polys], dtype=np.int64)
    flat = np.concatenate(polys) if polys else np.zeros(0, np.int64)
    return triangulate_csr(counts, flat)


def triangulate_csr(counts: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons given as corner counts (P,) and concatenated indices.

    Returns (F, 3) int64 triangles in polygon order and (F,) int64 polygon ids.
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    n_tri = np.maximum(counts - 2, 0)
    source = np.repeat(np.arange(len(counts), dtype=np.int64), n_tri)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    # j-th triangle of polygon i: corners 0, j + 1, j + 2
    j = np.arange(len(source), dtype=np.int64) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    base = first[source]
    tris = np.stack([indices[base], indices[base + j + 1], indices[base + j + 2]], axis=1)
    return tris.reshape(-1, 3), source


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
    welded_vertices: int = 0

    def warnings(self) -> list[str]:
        """One line per condition present, saying how it is handled."""
        out = []
        if self.welded_vertices:
            out.append(
                f"{self.welded_vertices} exactly coincident vertices welded "
                "(the format stores each triangle's corners)"
            )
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


def dual_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face pairs across every edge shared by exactly two faces.

    Returns
    -------
    pairs : (M, 2) int64
        The two faces of each manifold edge, smaller id first, sorted by edge.
    edge_vertices : (M, 2) int64
        The shared edge's vertices.
    """
    f = np.asarray(faces, dtype=np.int64)
    half = np.sort(np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    n = np.int64(half.max()) + 1 if len(half) else np.int64(1)
    keys = half[:, 0] * n + half[:, 1]  # half-edge 3f + k: corner k to k + 1 of face f
    order = np.argsort(keys, kind="stable")  # by edge, then by face
    return _two_face_runs(keys[order], order, n)


@numba.njit(cache=True)
def _two_face_runs(sorted_keys, order, n):
    """Pairs and vertices of the runs of exactly two equal keys (:func:`dual_edges`)."""
    m = len(sorted_keys)
    pairs = np.empty((m // 2, 2), np.int64)
    verts = np.empty((m // 2, 2), np.int64)
    out, i = 0, 0
    while i < m:
        j = i + 1
        while j < m and sorted_keys[j] == sorted_keys[i]:
            j += 1
        if j - i == 2:
            pairs[out, 0], pairs[out, 1] = order[i] // 3, order[i + 1] // 3
            verts[out, 0], verts[out, 1] = sorted_keys[i] // n, sorted_keys[i] % n
            out += 1
        i = j
    return pairs[:out], verts[:out]


@numba.njit(cache=True)
def _edge_runs(sorted_keys, order, forward, n_faces):
    """Edge counts from the half-edges sorted by vertex-pair key (``order[i]``: half-edge
    ``3f + k``; ``forward``: its corners in increasing vertex order): the edges with one
    face (boundary), with more than two (non-manifold), with two faces wound the same way
    (both forward or both backward); and the connected components of the faces through
    shared edges (union-find; manifold or not)."""
    parent = np.arange(n_faces)
    m = len(sorted_keys)
    boundary = nonmanifold = inconsistent = 0
    i = 0
    while i < m:
        j = i + 1
        while j < m and sorted_keys[j] == sorted_keys[i]:
            j += 1
        if j - i == 1:
            boundary += 1
        elif j - i > 2:
            nonmanifold += 1
        elif forward[order[i]] == forward[order[i + 1]]:
            inconsistent += 1
        for h in range(i + 1, j):
            a, b = _root(parent, order[i] // 3), _root(parent, order[h] // 3)
            if a != b:
                parent[max(a, b)] = min(a, b)
        i = j
    components = np.count_nonzero(parent == np.arange(n_faces))
    return boundary, nonmanifold, inconsistent, components


@numba.njit(cache=True)
def _root(parent, x):
    """The root of ``x``'s set, halving the path on the way."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


def _duplicate_faces(f: np.ndarray) -> int:
    """Faces with the same three vertices as an earlier face (in any order)."""
    srt = np.sort(f, axis=1)
    n = int(srt.max()) + 1 if srt.size else 1
    if n**3 < 2**63:  # one int64 key per face
        keys = np.sort((srt[:, 0] * n + srt[:, 1]) * n + srt[:, 2])
        return int(np.count_nonzero(keys[1:] == keys[:-1]))
    key = np.ascontiguousarray(srt).view(np.dtype((np.void, 24))).ravel()
    return len(f) - len(np.unique(key))


def check_mesh(mesh: Mesh) -> MeshReport:
    """Count degenerate and duplicate faces, edge valences, winding and components."""
    f = mesh.faces
    degenerate = int((mesh.areas <= 1e-14 * max(float(mesh.areas.max()), 1e-300)).sum())
    dup = _duplicate_faces(np.asarray(f, np.int64))
    # half-edge 3f + k: corner k to k + 1 of face f, keyed by its sorted vertex pair
    f64 = np.asarray(f, np.int64)
    tail, head = f64.ravel(), np.roll(f64, -1, axis=1).ravel()
    n = np.int64(f64.max()) + 1 if f64.size else np.int64(1)
    keys = np.minimum(tail, head) * n + np.maximum(tail, head)
    order = np.argsort(keys)
    # Consistent winding: the two half-edges of a manifold edge run in opposite directions.
    boundary, nonmanifold, inconsistent, n_comp = _edge_runs(
        keys[order], order, tail < head, len(f)
    )
    return MeshReport(
        faces=len(f),
        vertices=len(mesh.vertices),
        degenerate_faces=degenerate,
        duplicate_faces=int(dup),
        boundary_edges=boundary,
        nonmanifold_edges=nonmanifold,
        inconsistent_edges=inconsistent,
        components=int(n_comp),
        welded_vertices=int(mesh.welded),
    )
