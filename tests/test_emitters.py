"""The emitters' exact unoccluded light (harness.radiosity.emitters): summed over polygons'
boundary loops it equals the per-triangle sum, clipped or not, and a closed form."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from test_kernels import f_corner
from test_solver import obj, square

from harness.mesh import from_arrays
from harness.radiosity.emitters import emitters_of, unoccluded_light
from harness.radiosity.kernels import point_form_factor
from harness.radiosity.rooms import ceiling_light
from harness.radiosity.scene import SceneObject, make_scene, transform_mesh


@numba.njit(cache=True)
def per_triangle(points, normals, own, etri, enorm, eface, emission, out):
    """Test oracle, independent of the polygons: ``Σ_j E_j F(x, j)`` triangle by triangle."""
    phi = np.empty(3)
    for i in range(len(points)):
        for c in range(3):
            out[i, c] = 0.0
        for j in range(len(etri)):
            if eface[j] != own[i]:
                f = point_form_factor(etri[j], enorm[j], points[i], normals[i], phi)
                for c in range(3):
                    out[i, c] += emission[j, c] * f


def oracle(L, x, n, own):
    out = np.empty((len(x), 3))
    per_triangle(x, n, own, L.tri, L.normals, L.faces, L.emission, out)
    return out


def light(mesh, emit=1.0, name="light"):
    return SceneObject(name, mesh, np.zeros(3), np.asarray(emit, float) * np.ones(3))


def ring():
    """A 3 × 3 grid without its middle quad: one polygon with a hole (two loops)."""
    g = square(3)
    keep = np.abs(g.centroids[:, :2] - 0.5).max(axis=1) > 1 / 6
    return from_arrays(g.vertices, g.faces[keep], name="ring", normalise=False)


def l_shape():
    """A 2 × 2 grid without one quad: a non-convex polygon."""
    g = square(2)
    keep = ~((g.centroids[:, 0] > 0.5) & (g.centroids[:, 1] > 0.5))
    return from_arrays(g.vertices, g.faces[keep], name="l", normalise=False)


def placed(mesh, scale, rotate, at):
    return transform_mesh(mesh, scale, np.array(rotate, float), np.array(at, float))


LIGHTS = {
    "ceiling 3x3": lambda: [light(ceiling_light(subdivisions=3))],
    "tilted, two emissions": lambda: [
        light(placed(square(2), 0.7, [30, -20, 10], [1, 2, 2.5])),
        light(placed(square(1), 0.5, [180, 0, 0], [2, 1, 2.9]), [3.0, 2.0, 1.0], "light 2"),
    ],
    "ring": lambda: [light(placed(ring(), 1.0, [180, 0, 0], [1.5, 2.5, 2.8]))],
    "L": lambda: [light(placed(l_shape(), 1.0, [170, 5, 0], [1.5, 2.5, 2.8]))],
}


def receivers(L, n, rng):
    """Random points around the emitters with random normals, and points near their planes
    (1e-3 … 1e-12 of the extent off), near their boundary edges and with normals nearly in
    the plane of the light, so that many polygons straddle the receiver's plane."""
    corners = L.tri.reshape(-1, 3)
    c, ext = corners.mean(axis=0), float(np.ptp(corners, axis=0).max())
    x = c + rng.normal(size=(n, 3)) * ext
    nrm = rng.normal(size=(n, 3))
    k = n // 4  # near a loop's corner or edge
    e = rng.integers(0, len(L.loops), k)
    loop = np.searchsorted(L.loop_ptr, e, side="right") - 1
    nxt = np.where(e + 1 < L.loop_ptr[loop + 1], e + 1, L.loop_ptr[loop])
    along = L.loops[e] + rng.random((k, 1)) * (L.loops[nxt] - L.loops[e])
    x[:k] = along + rng.normal(size=(k, 3)) * ext * 10.0 ** rng.uniform(-9, -2, (k, 1))
    p = rng.integers(0, len(L.poly_normal), n)
    near = slice(k, 2 * k)  # just in front of or behind a polygon's plane
    off = np.einsum("ij,ij->i", x[near], L.poly_normal[p[near]]) - L.poly_offset[p[near]]
    x[near] -= off[:, None] * L.poly_normal[p[near]]
    x[near] += (
        L.poly_normal[p[near]]
        * ext
        * rng.choice([-1, 1], (k, 1))
        * 10.0 ** rng.uniform(-12, -3, (k, 1))
    )
    grazing = slice(2 * k, 3 * k)  # normals nearly in the light's plane
    nrm[grazing] = np.cross(L.poly_normal[p[grazing]], rng.normal(size=(k, 3)))
    nrm[grazing] += 1e-3 * rng.normal(size=(k, 3))
    return x, nrm / np.linalg.norm(nrm, axis=1)[:, None]


def conditioning(L, x):
    """(n,) ``ext / dist``: the light's extent over each point's distance to the nearest
    triangle edge or emitter plane. Near either, both sums lose digits: a cut or a
    triangle edge passes close to ``x``, and its ``ĉ`` comes from a cross product of nearly
    opposite vectors (measured: the two differ by at most ``10⁻¹⁶ E ext / dist``)."""
    a = L.tri.reshape(-1, 3)
    b = L.tri[:, [1, 2, 0]].reshape(-1, 3)
    u = b - a
    s = np.clip(np.einsum("nmk,mk->nm", x[:, None] - a, u) / (u * u).sum(1), 0.0, 1.0)
    d = np.linalg.norm(x[:, None] - (a + s[..., None] * u), axis=2).min(axis=1)
    side = np.abs(x @ L.poly_normal.T - L.poly_offset).min(axis=1)
    return float(np.ptp(a, axis=0).max()) / np.minimum(d, side)


@pytest.mark.parametrize("name", list(LIGHTS))
def test_polygons_equal_the_triangle_sum(name):
    """Random points and normals, many near the planes and edges: the polygon sums equal
    the per-triangle sums to 1e-12 relative, clipped or not, but for the rounding both
    carry near an edge or the plane (:func:`conditioning`, 10× the largest measured); the
    random quarter of the points to 1e-12 relative and 1e-14 of the emission absolute."""
    scene = make_scene(LIGHTS[name]())
    L = emitters_of(scene)
    x, n = receivers(L, 20_000, np.random.default_rng(3))
    own = np.full(len(x), -1)
    got = np.empty((len(x), 3))
    unoccluded_light(L, x, n, own, got)
    want = oracle(L, x, n, own)
    rounding = 1e-15 * L.emission.max() * conditioning(L, x)
    assert (np.abs(got - want) <= 1e-12 * np.abs(want) + rounding[:, None]).all()
    lit = want.max(axis=1) > 0
    generic = slice(3 * len(x) // 4, None)  # random points (:func:`receivers`' last quarter)
    E = L.emission.max()
    assert (np.abs(got - want)[generic] <= 1e-12 * np.abs(want[generic]) + 1e-14 * E).all()
    d = ((L.loops[None] - x[:, None]) * n[:, None]).sum(axis=2)  # corners over x's plane
    straddles = (d < 0).any(axis=1) & (d > 0).any(axis=1)
    assert lit.mean() > 0.3 and (straddles & lit).mean() > 0.1  # both cases are exercised


def test_polygons_of_lights():
    """The ceiling light's 18 triangles are one square loop; the ring is one polygon of
    two loops (4 corners each); the two tilted lights are two polygons."""
    L = emitters_of(make_scene(LIGHTS["ceiling 3x3"]()))
    assert len(L.faces) == 18 and len(L.poly_ptr) == 2 and np.diff(L.loop_ptr).tolist() == [4]
    R = emitters_of(make_scene(LIGHTS["ring"]()))
    assert len(R.poly_ptr) == 2 and np.diff(R.loop_ptr).tolist() == [4, 4]
    assert len(emitters_of(make_scene(LIGHTS["tilted, two emissions"]())).poly_ptr) == 3
    assert np.diff(emitters_of(make_scene(LIGHTS["L"]())).loop_ptr).tolist() == [6]


@pytest.mark.parametrize("h", [0.05, 0.5, 2.0])
def test_under_the_centre_of_the_ceiling_light(h):
    """At ``h`` under the centre of the a × b ceiling light: facing it, Howell's closed
    form ``4 f(a/2, b/2, h)``; facing sideways (+y, the receiver's plane cuts the light in
    half), the half's edge sum ``(1/2π) (2 atan(a/2h) − 2 (h/r) atan(a/2r))``,
    ``r = √(h² + b²/4)`` (the cut edge and the far edge; the side edges are ⊥ to y), to
    1e-12 each."""
    a, b = 1.0, 0.6
    scene = make_scene([light(ceiling_light((a, b), 3.0, (2.0, 2.0), 2), emit=2.0)])
    L = emitters_of(scene)
    x = (np.array([[2.0, 2.0, 3.0 - h]]) - scene.mesh.offset) / scene.mesh.scale
    got = np.empty((2, 3))
    unoccluded_light(L, np.repeat(x, 2, axis=0), np.array([[0.0, 0, 1], [0, 1, 0]]),
                     np.array([-1, -1]), got)  # fmt: skip
    r = np.hypot(h, b / 2)
    side = (2 * np.arctan(a / (2 * h)) - 2 * h / r * np.arctan(a / (2 * r))) / (2 * np.pi)
    np.testing.assert_allclose(got[:, 0], 2.0 * np.array([4 * f_corner(a / 2, b / 2, h), side]),
                               rtol=1e-12)  # fmt: skip


def test_points_on_the_light_itself():
    """A point on an emitter face skips that face, as the per-triangle sum does (the other
    faces of its plane give 0: it is not in front of them)."""
    scene = make_scene([light(ceiling_light(subdivisions=2)), obj("floor", square(2))])
    L = emitters_of(scene)
    x = scene.mesh.centroids[L.faces]
    n = scene.mesh.normals[L.faces]
    got = np.empty((len(x), 3))
    unoccluded_light(L, x, n, L.faces, got)
    np.testing.assert_array_equal(got, oracle(L, x, n, L.faces))
