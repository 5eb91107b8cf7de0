"""Solver: the final ray gather (one pass of cosine rays per face from the converged solution)."""

from __future__ import annotations

import numpy as np
import pytest
from test_solver import E_RGB, RHO_RGB, furnace, parallel_squares, perpendicular_squares

from harness.radiosity.patches import make_patches
from harness.radiosity.ray_gather import ray_gather
from harness.radiosity.solver import solve
from harness.radiosity.volume import build_nodes
from harness.rays import RayScene

B_FURNACE = E_RGB / (1 - RHO_RGB)


def per_face(scene):
    """Every face its own gather patch: the per-face gather."""
    return make_patches(build_nodes(scene), 0.0, 0.0)


@pytest.mark.parametrize("kind", ["box", "statue"])
@pytest.mark.parametrize("size", [0.0, 0.5])
def test_exact_solution_is_a_fixed_point(kind, size):
    """In a closed furnace every ray ends on a front face, so a pass from the exact
    ``B = E/(1 − ρ)`` returns it at every face, to rounding (with or without a direct term
    ``D = E``, the rays then gathering ``B − E``): per face, and with patches up to half
    the scene's diagonal and 30° (the patch estimate is self-normalised)."""
    scene = furnace(kind)
    nodes = build_nodes(scene)
    diag = float(np.linalg.norm(nodes.box_hi[nodes.root] - nodes.box_lo[nodes.root]))
    patches = make_patches(nodes, size * diag, 30.0)
    assert (len(patches.node) < scene.n_faces) == (size > 0)
    B = np.broadcast_to(B_FURNACE, (scene.n_faces, 3)).copy()
    H = B - scene.emission
    with RayScene(scene.mesh, threads=2) as rays:
        for direct in (None, scene.emission):
            Bn, Hn, cast, _ = ray_gather(rays, scene, patches, B, H, direct, 4, seed=3)
            np.testing.assert_allclose(Bn, B, rtol=1e-12)
            np.testing.assert_allclose(scene.emission + scene.reflectance * Hn, Bn, rtol=1e-12)
            assert cast >= 4 * scene.n_faces


@pytest.mark.parametrize(
    ("make", "exact"), [(parallel_squares, 0.19982), (perpendicular_squares, 0.20004)]
)
def test_unbiased_form_factor(make, exact):
    """From a given ``B`` (the emitting square 1, the receiver 0) the receiver's gathered
    irradiance is ``F B``: its two triangles' area mean matches the closed-form ``F``
    within 3.5 standard errors of 2 × 4096 cosine rays (binomial; stratification only
    lowers it)."""
    scene = make(1)
    B = scene.emission.copy()
    with RayScene(scene.mesh, threads=2) as rays:
        Bn, Hn, _, _ = ray_gather(
            rays, scene, per_face(scene), B, np.zeros_like(B), None, 4096, seed=1
        )
    lo, hi = scene.object_ranges[1]
    a = scene.areas[lo:hi]
    sigma = np.sqrt(exact * (1 - exact) / (2 * 4096))
    np.testing.assert_allclose((a * Hn[lo:hi, 0]).sum() / a.sum(), exact, atol=3.5 * sigma)
    np.testing.assert_array_equal(Bn[lo:hi], 0.0)  # ρ = 0: B = E + ρ H


def test_statue_furnace_one_pass():
    """The room with a statue (furnace, no direct term): the links' worst faces are off by
    16–23% (r/g/b), shared cluster light on the statue's and pedestal's faces; one pass of
    16 rays per face brings the worst to ≤ 12% and the area mean within 1%, passes until
    converged (the default) to the tolerance.

    Measured at the default epsilon: worst 15.9 / 19.2 / 22.8% → 4.4 / 6.8 / 10.0% after one
    pass (a single pass only scales each face's error of what it sees by ρ and averages it)
    → 0.02% converged (12 passes)."""
    scene = furnace("statue")
    r = solve(scene, direct_samples=0, final_rays=0)
    with RayScene(scene.mesh, threads=2) as rays:
        p = per_face(scene)
        Bn, _, _, made = ray_gather(rays, scene, p, r.B, r.H, None, 16, seed=0)
        Bc, _, _, conv = ray_gather(rays, scene, p, r.B, r.H, None, 16, seed=0, passes=0)
    assert made == 1 and conv > 1
    before = np.abs(r.B / B_FURNACE - 1).max(axis=0)
    after = np.abs(Bn / B_FURNACE - 1).max(axis=0)
    assert (after <= 0.6 * before).all(), (before, after)
    assert (after <= 0.12).all(), after
    mean = (scene.areas[:, None] * Bn).sum(axis=0) / scene.areas.sum()
    np.testing.assert_allclose(mean, B_FURNACE, rtol=0.01)
    np.testing.assert_allclose(Bc, np.broadcast_to(B_FURNACE, Bc.shape), rtol=1e-3)
