"""The one point-to-triangle kernel (harness.radiosity.kernels): closed forms (point under a
square, on the axis of a disc), its clipping rule, and Monte-Carlo means of 10⁶ samples."""

from __future__ import annotations

import numpy as np
import pytest

from harness.radiosity.kernels import lambert_vector, point_form_factor
from harness.sampling import triangle_points

UP, DOWN = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])


def ff(tri, n_src, x, n_rcv):
    return point_form_factor(
        np.asarray(tri, float), n_src, np.asarray(x, float), n_rcv, np.empty(3)
    )


def f_corner(a, b, h):
    """Howell B-3: element at distance h below a corner of a parallel a × b rectangle."""
    x, y = a / h, b / h
    sx, sy = np.sqrt(1 + x * x), np.sqrt(1 + y * y)
    return (x / sx * np.arctan(y / sx) + y / sy * np.arctan(x / sy)) / (2 * np.pi)


def unit_square(h):
    """Two triangles of [0, 1]² at height h, front side down."""
    p = np.array([[0, 0, h], [0, 1, h], [1, 1, h], [1, 0, h]], float)
    return [p[[0, 1, 2]], p[[0, 2, 3]]]


@pytest.mark.parametrize("h", [0.1, 1.0, 7.0])
def test_unit_square_over_a_point_matches_howell(h):
    for x, exact in [((0, 0, 0), f_corner(1, 1, h)), ((0.5, 0.5, 0), 4 * f_corner(0.5, 0.5, h))]:
        got = sum(ff(t, DOWN, x, UP) for t in unit_square(h))
        np.testing.assert_allclose(got, exact, rtol=1e-12)


@pytest.mark.parametrize("h", [0.2, 1.0, 3.0])
def test_regular_polygon_on_the_axis_between_its_discs(h):
    """A regular 512-gon of radius 1 (a fan of triangles) lies between the discs of radius
    cos(π/512) and 1, and the point-to-parallel-disc factor is R²/(R² + h²)."""
    n = 512
    a = 2 * np.pi * np.arange(n + 1) / n
    rim = np.column_stack([np.cos(a), -np.sin(a), np.full(n + 1, h)])  # clockwise from below
    c = np.array([0.0, 0.0, h])
    got = sum(ff(np.array([c, rim[k], rim[k + 1]]), DOWN, np.zeros(3), UP) for k in range(n))
    r_in = np.cos(np.pi / n)
    assert r_in**2 / (r_in**2 + h * h) < got < 1 / (1 + h * h)


def mc_kernel(tri, n_src, x, n_rcv, n=1_000_000, seed=0):
    """Monte-Carlo mean and standard error of F = A · E[cos⁺θx cos⁺θy / (π r²)] and of the
    irradiance vector A · E[cos⁺θy ω / (π r²)] (ω unit from x to y) over area-uniform y."""
    y = triangle_points(tri[None], np.random.default_rng(seed).random((1, n, 2)))[0]
    d = y - x
    r2 = (d * d).sum(1)
    w = d / np.sqrt(r2)[:, None]
    cy = np.maximum(-(w @ n_src), 0.0)
    area = 0.5 * np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0]))
    g = area * cy / (np.pi * r2)
    f = g * np.maximum(w @ n_rcv, 0.0)
    vec = g[:, None] * w
    return f.mean(), f.std() / np.sqrt(n), vec.mean(0), vec.std(0) / np.sqrt(n)


TILTED = np.array([[-0.6, -0.4, 1.0], [0.9, -0.3, 0.8], [0.1, 0.7, 1.3]])


def normal_of(t):
    n = np.cross(t[1] - t[0], t[2] - t[0])
    return n / np.linalg.norm(n)


def test_clipped_by_the_receiver_plane_matches_monte_carlo():
    """A receiver tilted so the triangle straddles its plane: the clipped exact factor
    equals the 10⁶-sample mean of the clamped kernel within 4 standard errors."""
    t = TILTED
    n_src = -normal_of(t) if normal_of(t)[2] > 0 else normal_of(t)  # front faces down
    n_rcv = np.array([0.9, 0.0, 0.3]) / np.sqrt(0.9)
    x = np.array([0.1, 0.0, 0.0])
    assert ((t - x) @ n_rcv < 0).sum() == 1  # one corner behind the receiver's plane
    exact = ff(t, n_src, x, n_rcv)
    mean, se, _, _ = mc_kernel(t, n_src, x, n_rcv)
    assert abs(exact - mean) <= 4 * se
    phi = np.empty(3)
    lambert_vector(t, n_src, x, UP, phi)  # the whole triangle's vector, unclipped
    assert abs(phi @ n_rcv - exact) > 10 * se  # so the clipping is what the MC confirms


def test_irradiance_vector_matches_monte_carlo_and_the_side_rule():
    t = TILTED
    n_src = -normal_of(t) if normal_of(t)[2] > 0 else normal_of(t)
    x = np.zeros(3)
    phi = np.empty(3)
    lambert_vector(t, n_src, x, UP, phi)  # UP sees all of the triangle: no clipping
    _, _, mean, se = mc_kernel(t, n_src, x, UP)
    assert (np.abs(phi - mean) <= 4 * se).all()
    assert phi @ n_src < 0  # points from x towards the source
    # behind the source (x on its back side) and a receiver facing away: zero
    lambert_vector(t, -n_src, x, UP, phi)
    np.testing.assert_array_equal(phi, 0.0)
    assert ff(t, n_src, x, DOWN) == 0.0
