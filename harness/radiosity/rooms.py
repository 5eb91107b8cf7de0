"""Scene geometry built in scene units: an inward-facing room and a ceiling light.

The ``procedural:room`` and ``procedural:ceiling_light`` meshes of a scene file
(:mod:`harness.radiosity.scene`); each parameter error is one line naming the key.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harness.errors import HarnessError
from harness.mesh import Mesh, from_arrays

ROOM_SIDES = ("floor", "ceiling", "left", "right", "front", "back")
"""The sides :func:`room` can build."""


def _grid_quad(corner: np.ndarray, u: np.ndarray, v: np.ndarray, nu: int, nv: int):
    """Vertices and CCW faces (front towards u × v) of a rectangle split into nu × nv quads."""
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    verts = corner + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * (nv + 1) + j).ravel()
    b, c, d = a + (nv + 1), a + (nv + 2), a + 1
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def _weld(verts: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices (exact grid points) so walls share their edges."""
    key = np.round(verts, 9)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    first = np.full(len(uniq), -1, dtype=np.int64)
    first[inv[::-1]] = np.arange(len(verts))[::-1]
    return verts[first], inv.ravel()[faces]


def room(
    size: tuple[float, float, float] = (4.0, 4.0, 3.0),
    subdivisions: int = 8,
    name: str = "room",
    sides: tuple[str, ...] | list[str] = ROOM_SIDES,
) -> Mesh:
    """A box ``[0, sx] × [0, sy] × [0, sz]`` with faces facing inward, floor at z = 0.

    Parameters
    ----------
    size : (3,) float
        Extent along x, y, z, scene units.
    subdivisions : int
        Each side is a ``subdivisions × subdivisions`` grid of quads (2 triangles each).
    sides : sequence of str
        Which sides to build, from ``floor`` (z = 0), ``ceiling`` (z = sz), ``left``
        (x = 0), ``right`` (x = sx), ``front`` (y = 0), ``back`` (y = sy); e.g. to
        give walls of a Cornell box their own reflectance as separate objects.

    Returns
    -------
    Mesh
        Unnormalised (scene units); closed and consistently wound when all six sides are built.
    """
    sx, sy, sz = _numbers(size, 3, "room", "size")
    n = _count(subdivisions, "room")
    if min(sx, sy, sz) <= 0:
        raise HarnessError(f"room: key 'size': need positive values, got {size}")
    if isinstance(sides, str):
        sides = (sides,)
    if not isinstance(sides, list | tuple):
        raise HarnessError(f"room: key 'sides': expected a list of names, got {sides!r}")
    bad = [s for s in sides if s not in ROOM_SIDES]
    if bad or not sides:
        raise HarnessError(f"room: unknown sides {bad} (choose from {', '.join(ROOM_SIDES)})")
    X, Y, Z = np.array([sx, 0, 0]), np.array([0, sy, 0]), np.array([0, 0, sz])
    o = np.zeros(3)
    # corner, u, v with u × v pointing into the box.
    spec = {
        "floor": (o, X, Y),
        "ceiling": (Z, Y, X),
        "left": (o, Y, Z),
        "right": (X, Z, Y),
        "front": (o, Z, X),
        "back": (Y, X, Z),
    }
    verts, faces, base = [], [], 0
    for side in ROOM_SIDES:
        if side not in sides:
            continue
        v, f = _grid_quad(*spec[side], n, n)
        verts.append(v)
        faces.append(f + base)
        base += len(v)
    v, f = _weld(np.concatenate(verts), np.concatenate(faces))
    return from_arrays(v, f, name=name, normalise=False)


def ceiling_light(
    size: tuple[float, float] = (1.0, 1.0),
    height: float = 2.99,
    center: tuple[float, float] = (2.0, 2.0),
    subdivisions: int = 2,
    name: str = "light",
) -> Mesh:
    """A horizontal rectangle at z = ``height`` facing down (-z), ``subdivisions²`` quads."""
    w, d = _numbers(size, 2, "ceiling_light", "size")
    cx, cy = _numbers(center, 2, "ceiling_light", "center")
    (h,) = _numbers([height], 1, "ceiling_light", "height")
    n = _count(subdivisions, "ceiling_light")
    if min(w, d) <= 0:
        raise HarnessError(f"ceiling_light: key 'size': need positive values, got {size}")
    corner = np.array([cx - w / 2, cy - d / 2, h])
    v, f = _grid_quad(corner, np.array([0, d, 0.0]), np.array([w, 0, 0.0]), n, n)
    return from_arrays(v, f, name=name, normalise=False)


def _numbers(value: Any, n: int, what: str, key: str) -> tuple[float, ...]:
    """``n`` finite numbers from a list/tuple parameter, or a one-line error naming ``key``."""
    if (
        isinstance(value, list | tuple | np.ndarray)
        and len(value) == n
        and all(isinstance(x, int | float | np.number) and not isinstance(x, bool) for x in value)
        and np.isfinite(np.asarray(value, dtype=np.float64)).all()
    ):
        return tuple(float(x) for x in value)
    raise HarnessError(f"{what}: key {key!r}: expected {n} finite numbers, got {value!r}")


def _count(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise HarnessError(f"{what}: key 'subdivisions': expected an integer >= 1, got {value!r}")
    return int(value)
