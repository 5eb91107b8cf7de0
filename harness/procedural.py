"""Procedural test models: surfaces with known projected areas, and stand-ins for the thesis models.

Every generator is deterministic (``seed`` where randomness is used) and returns
a :class:`~harness.mesh.Mesh`; pass ``normalise=False`` to keep the stated
dimensions (useful for analytic oracles). Faces are wound counter-clockwise
seen from the front; "front" is given per model.
"""

from __future__ import annotations

import numpy as np

from harness.errors import HarnessError
from harness.mesh import Mesh, from_arrays


def midpoint_subdivide(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One 1-to-4 midpoint subdivision (flat: the surface is unchanged).

    Parameters
    ----------
    v : (V, 3) float
    f : (F, 3) int

    Returns
    -------
    vertices : (V + E, 3) float64
        ``v`` then one midpoint per edge.
    faces : (4F, 3) int64
        The corner triangles at each original corner, then the middle ones; children of
        face ``i`` are faces ``i + k·F``.
    """
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, inv = np.unique(e, axis=0, return_inverse=True)
    mid = v[uniq].mean(axis=1)
    m = inv.ravel().reshape(3, -1).T + len(v)
    a, b, c = f.T
    ab, bc, ca = m.T
    faces = np.concatenate(
        [np.stack(x, 1) for x in ([a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca])]
    )
    return np.concatenate([v, mid]), faces


def _quad_grid(nu: int, nv: int, wrap_u: bool = False) -> np.ndarray:
    """Triangles of an (nu+1) x (nv+1) vertex grid (u-major); two per cell, (F, 3) int64.

    With ``wrap_u`` the grid has ``nu`` distinct columns and column ``nu`` is column 0.
    """
    cols = nu if wrap_u else nu + 1
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    i, j = i.ravel(), j.ravel()
    i1 = (i + 1) % cols if wrap_u else i + 1
    rows = nv + 1
    a, b = i * rows + j, i1 * rows + j
    c, d = i1 * rows + j + 1, i * rows + j + 1
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


def grid(
    nx: int = 16,
    ny: int = 16,
    size: float = 1.0,
    bumps: float = 0.0,
    seed: int = 0,
    normalise: bool = True,
) -> Mesh:
    """Planar square grid in z = 0 (front +z), 2·nx·ny faces.

    ``bumps`` > 0 adds deterministic random heights of that amplitude, which
    removes exact cost ties from clustering.
    """
    x, y = np.meshgrid(np.linspace(0, size, nx + 1), np.linspace(0, size, ny + 1), indexing="ij")
    z = np.zeros_like(x)
    if bumps:
        z = bumps * np.random.default_rng(seed).standard_normal(x.shape)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    return from_arrays(v, _quad_grid(nx, ny), name=f"grid_{nx}x{ny}", normalise=normalise)


def disc(rings: int = 8, sectors: int = 32, radius: float = 1.0, normalise: bool = True) -> Mesh:
    """Flat disc in z = 0 (front +z) with a centre vertex; area -> πr² as sectors grow."""
    return revolve(
        np.stack([np.linspace(0, radius, rings + 1), np.zeros(rings + 1)], 1),
        sectors,
        name="disc",
        normalise=normalise,
    )


def revolve(profile: np.ndarray, n_around: int, name: str, normalise: bool = True) -> Mesh:
    """Surface of revolution about z of a profile polyline.

    Parameters
    ----------
    profile : (P, 2) float
        (r, z) points; an end with r = 0 becomes a single pole vertex.
    n_around : int
        Segments around the axis.

    The front side is to the left of the profile's direction of travel in the
    (r, z) half-plane, rotated: travelling outwards (+r) gives a +z normal.
    """
    p = np.asarray(profile, dtype=np.float64)
    phi = 2 * np.pi * np.arange(n_around) / n_around
    r, z = p[:, 0], p[:, 1]
    v = np.stack(
        [np.outer(np.cos(phi), r).ravel(), np.outer(np.sin(phi), r).ravel(), np.tile(z, n_around)],
        1,
    )
    faces = _quad_grid(n_around, len(p) - 1, wrap_u=True)[:, ::-1]
    # Weld pole vertices (r == 0) onto the first copy, then drop collapsed triangles.
    rows = len(p)
    remap = np.arange(len(v))
    for k in np.flatnonzero(r == 0):
        remap[k::rows] = k
    faces = remap[faces]
    keep = (
        (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    )
    faces = faces[keep]
    used, faces = np.unique(faces, return_inverse=True)
    return from_arrays(v[used], faces.reshape(-1, 3), name=name, normalise=normalise)


def sawtooth_sheet(
    teeth: int = 4,
    pitch: float = 1.0,
    height: float = 0.5,
    width: float = 2.0,
    segments: int = 4,
    half_tooth_end: bool = False,
    normalise: bool = True,
) -> Mesh:
    """The thesis's 2D sawtooth (Fig. 39) extruded along y into a sheet; front +z.

    The profile in the (x, z) plane runs from (0, 0) over ``teeth`` symmetric
    teeth of the given pitch and height back to z = 0. With ``half_tooth_end``
    (Fig. 41) the profile stops at the top of an extra rising half tooth, so
    the end points are at different heights and the side-on SUPA is wrong.
    ``segments`` subdivides each slope and the extrusion.
    """
    xs = [0.0]
    zs = [0.0]
    for t in range(teeth):
        x0 = t * pitch
        for k in range(1, segments + 1):
            xs.append(x0 + 0.5 * pitch * k / segments)
            zs.append(height * k / segments)
        for k in range(1, segments + 1):
            xs.append(x0 + 0.5 * pitch + 0.5 * pitch * k / segments)
            zs.append(height * (1 - k / segments))
    if half_tooth_end:
        x0 = teeth * pitch
        for k in range(1, segments + 1):
            xs.append(x0 + 0.5 * pitch * k / segments)
            zs.append(height * k / segments)
    return extrude_profile(np.stack([xs, zs], 1), width, segments, "sawtooth", normalise)


def extrude_profile(
    profile_xz: np.ndarray, width: float, segments: int, name: str, normalise: bool = True
) -> Mesh:
    """Extrude an (x, z) polyline along y over [0, width]; front side faces +z for a rising x."""
    p = np.asarray(profile_xz, dtype=np.float64)
    ys = np.linspace(0, width, segments + 1)
    v = np.stack([np.repeat(p[:, 0], len(ys)), np.tile(ys, len(p)), np.repeat(p[:, 1], len(ys))], 1)
    return from_arrays(v, _quad_grid(len(p) - 1, segments), name=name, normalise=normalise)


def crinkled_sheet(
    nx: int = 32,
    ny: int = 32,
    amplitude: float = 0.05,
    waves: float = 4.0,
    normalise: bool = True,
) -> Mesh:
    """A unit square height field z = a·sin(2πkx)·sin(2πky) (front +z): flat but crinkled."""
    x, y = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij")
    z = amplitude * np.sin(2 * np.pi * waves * x) * np.sin(2 * np.pi * waves * y)
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    return from_arrays(v, _quad_grid(nx, ny), name="crinkled", normalise=normalise)


def hemisphere(
    rings: int = 16, sectors: int = 48, radius: float = 1.0, normalise: bool = True
) -> Mesh:
    """Upper hemisphere (z >= 0), open at the equator, front side outwards."""
    t = np.linspace(0, np.pi / 2, rings + 1)
    profile = np.stack([radius * np.sin(t), radius * np.cos(t)], 1)
    profile[0, 0] = 0.0
    return revolve(profile, sectors, name="hemisphere", normalise=normalise)


def sphere(subdivisions: int = 3, radius: float = 1.0, normalise: bool = True) -> Mesh:
    """Closed icosphere (20·4**subdivisions faces), front side outwards."""
    g = (1 + 5**0.5) / 2
    v = np.array(
        [
            [-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0],
            [0, -1, g], [0, 1, g], [0, -1, -g], [0, 1, -g],
            [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1],
        ],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [
            [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
            [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
            [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
            [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
        ],
        dtype=np.int64,
    )  # fmt: skip
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = v[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = inv.ravel().reshape(3, -1).T + len(v)
        a, b, c = f.T
        ab, bc, ca = m.T
        f = np.concatenate(
            [np.stack(x, 1) for x in ([a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca])]
        )
        v = np.concatenate([v, mid])
    return from_arrays(radius * v, f, name="sphere", normalise=normalise)


def teacup(n_around: int = 22, normalise: bool = True) -> Mesh:
    """Teacup-like closed surface of revolution, about 1,000 faces (stand-in for Fig. 55 left).

    Profile: outer foot, outer wall flaring to a rounded lip, inner wall and
    inner floor; front side outwards (and upwards inside the cup).
    """
    s = np.linspace(0, 1, 9)
    outer = np.stack([0.55 + 0.45 * s**0.8, 0.1 + 0.9 * s], 1)  # outer wall, rising
    lip_t = np.linspace(0, np.pi, 5)[1:-1]
    lip = np.stack([1.0 - 0.03 + 0.03 * np.cos(lip_t), 1.0 + 0.03 * np.sin(lip_t)], 1)
    depth = s[::-1][:-1]  # 1 -> 0 down the inside, lip excluded
    inner = np.stack([0.52 + 0.42 * depth**1.25, 0.16 + 0.84 * depth], 1)
    floor = np.stack([np.linspace(0.52, 0.0, 4)[1:], np.full(3, 0.16)], 1)
    foot = np.stack([[0.0, 0.45, 0.55], [0.0, 0.0, 0.1]], 1)
    profile = np.concatenate([foot, outer[1:], lip, inner, floor])[::-1]
    # Travel: inner floor centre outwards, up the inside, over the lip, down the
    # outside to the foot's centre: the left-hand side is the front everywhere.
    return revolve(profile, n_around, name="teacup", normalise=normalise)


def pipe_fitting(
    n_around: int = 32, rings: int = 172, radius: float = 0.15, normalise: bool = True
) -> Mesh:
    """A swept tube (straight, 90° bend, straight), about 11,000 faces: stand-in for Fig. 55 right.

    Open at both ends; the front side is the outside of the tube.
    """
    t = np.linspace(0, 1, rings + 1)
    # Centre line: along +x for 1.0, a quarter circle of radius 0.5, then along +y for 1.0.
    L1, Rb, L2 = 1.0, 0.5, 1.0
    total = L1 + 0.5 * np.pi * Rb + L2
    sarc = t * total
    pts, tan = np.zeros((len(t), 3)), np.zeros((len(t), 3))
    for k, s in enumerate(sarc):
        if s <= L1:
            pts[k], tan[k] = [s, 0, 0], [1, 0, 0]
        elif s <= L1 + 0.5 * np.pi * Rb:
            a = (s - L1) / Rb
            pts[k] = [L1 + Rb * np.sin(a), Rb * (1 - np.cos(a)), 0]
            tan[k] = [np.cos(a), np.sin(a), 0]
        else:
            pts[k], tan[k] = [L1 + Rb, Rb + (s - L1 - 0.5 * np.pi * Rb), 0], [0, 1, 0]
    binormal = np.array([0.0, 0.0, 1.0])
    normal = np.cross(binormal, tan)
    phi = 2 * np.pi * np.arange(n_around) / n_around
    ring = np.cos(phi)[:, None, None] * normal[None] + np.sin(phi)[:, None, None] * binormal
    v = (pts[None] + radius * ring).reshape(-1, 3)
    faces = _quad_grid(n_around, rings, wrap_u=True)
    return from_arrays(v, faces, name="pipe_fitting", normalise=normalise)


def overlapping_fold(
    turns: float = 1.25,
    r_inner: float = 0.4,
    r_outer: float = 1.0,
    rise: float = 0.3,
    n_around: int = 32,
    n_radial: int = 3,
    normalise: bool = True,
) -> Mesh:
    """A helical ramp that winds more than once around z and so overlaps itself (Fig. 50).

    One connected, consistently oriented sheet (front +z everywhere): the annulus
    ``r_inner <= r <= r_outer`` swept through ``turns`` turns while rising ``rise``
    per turn. Seen from above, the sector where the ramp lies over itself has
    winding number 2 with respect to its projected boundary and SUPA counts it
    twice: with ``turns = 1.25`` the w = 2 region is 1/4 of the projected annulus.
    ``n_around`` segments per turn (so the layers' projections coincide).
    """
    n_u = max(1, round(n_around * turns))
    u = np.linspace(0.0, 2 * np.pi * turns, n_u + 1)
    r = np.linspace(r_inner, r_outer, n_radial + 1)
    uu, rr = np.meshgrid(u, r, indexing="ij")
    v = np.stack([rr * np.cos(uu), rr * np.sin(uu), rise * uu / (2 * np.pi)], 2).reshape(-1, 3)
    # Grid rows run along the angle and columns outwards: e_phi x e_r = -z, so flip to face +z.
    faces = _quad_grid(n_u, n_radial)[:, ::-1]
    return from_arrays(v, faces, name="overlapping_fold", normalise=normalise)


GENERATORS = {
    "grid": grid,
    "disc": disc,
    "sawtooth": sawtooth_sheet,
    "crinkled": crinkled_sheet,
    "hemisphere": hemisphere,
    "sphere": sphere,
    "teacup": teacup,
    "pipe_fitting": pipe_fitting,
    "overlapping_fold": overlapping_fold,
}


def generate(name: str, **params) -> Mesh:
    """Build a procedural model by name (``procedural:NAME`` in configs)."""
    if name not in GENERATORS:
        raise HarnessError(
            f"procedural:{name}: unknown model (choose from {', '.join(sorted(GENERATORS))})"
        )
    try:
        return GENERATORS[name](**params)
    except TypeError as exc:
        raise HarnessError(f"procedural:{name}: bad parameters ({exc})") from None
