"""Solver: the final ray gather (one pass of cosine rays per face from the converged solution)."""

from __future__ import annotations

import numpy as np
import pytest
from test_solver import E_RGB, RHO_RGB, furnace, parallel_squares, perpendicular_squares

from harness.radiosity.patches import make_patches, patch_hits
from harness.radiosity.ray_gather import GATHER_BOOST, _merge, ray_gather, ray_std
from harness.radiosity.reference_rays import coincident_of, waterfill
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


def _objective(x, N):
    return float((x / np.sqrt(N)).sum())


@pytest.mark.parametrize("floors", ["equal", "varied"])
def test_waterfill_is_the_floored_optimum(floors):
    """Water-filling: at least ``n`` per patch, about ``(1 + extra) n G`` in all, and no
    allocation of that total with that floor has a smaller area-weighted standard error
    ``Σ x / √N``: not the uniform one, not moves of ``n`` rays between patches (beyond
    1e-4, the rounding to multiples of ``n``); the unfloored patches share one ``λ``."""
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.lognormal(-12, 1.5, 500), rng.lognormal(-4, 0.5, 20), [0.0] * 5])
    n = 8
    floor = np.full(len(x), n) if floors == "equal" else n * rng.integers(1, 4, len(x))
    N = waterfill(x, floor, floor.sum() + n * len(x), n)
    assert (N >= floor).all() and (N % n == 0).all() and (N[-5:] == floor[-5:]).all()
    assert abs(N.sum() - floor.sum() - n * len(x)) <= n * (N > floor).sum() / 2 + n
    best = _objective(x, N)
    assert best < _objective(x, np.full(len(x), N.sum() / len(x)))
    for _ in range(300):  # moving n rays from an unfloored patch: no better (but rounding)
        i, j = rng.choice(np.flatnonzero(N > floor)), rng.integers(len(x))
        if i != j:
            M = N.copy()
            M[i] -= n
            M[j] += n
            assert _objective(x, M) >= best * (1 - 1e-4), (i, j)
    # the unfloored patches share one λ: N ∝ x^(2/3) up to the rounding
    up = N > floor
    lam = N[up] / x[up] ** (2 / 3)
    assert lam.max() / lam.min() < 1 + 1.0 / (N[up].min() / n)
    np.testing.assert_array_equal(waterfill(x, floor, floor.sum(), n), floor)


def test_ray_std_and_merge_are_their_numpy_oracles():
    """``ray_std`` is numpy's per-patch ``std(ddof=1)`` over the kept rays (escaped and back
    hits gather 0, dropped rays are left out); ``_merge`` puts each patch's second set after
    its first, the offsets the running totals."""
    rng = np.random.default_rng(2)
    counts = np.array([4, 0, 6, 3])
    hits = rng.integers(-3, 5, counts.sum()).astype(np.int32)
    u = rng.normal(size=(counts.sum(), 3))
    u[hits == -3] = 0.0
    R = rng.random(5)
    off = np.concatenate([[0], np.cumsum(counts)])
    want = []
    for g in range(len(counts)):
        h, kept = hits[off[g] : off[g + 1]], (u[off[g] : off[g + 1]] != 0).any(axis=1)
        L = np.where(h >= 0, R[np.maximum(h, 0)], 0.0)[kept]
        want.append(np.std(L, ddof=1) if len(L) > 1 else 0.0)
    np.testing.assert_allclose(ray_std(hits, counts, u, R), want, rtol=1e-12, atol=1e-15)
    c2 = np.array([2, 1, 0, 4])
    h2 = rng.integers(0, 5, c2.sum()).astype(np.int32)
    u2 = rng.normal(size=(c2.sum(), 3))
    hm, om, um = _merge(hits, u, counts, h2, u2, c2)
    o2 = np.concatenate([[0], np.cumsum(c2)])
    np.testing.assert_array_equal(om, np.concatenate([[0], np.cumsum(counts + c2)]))
    for g in range(len(counts)):
        a, b = slice(off[g], off[g + 1]), slice(o2[g], o2[g + 1])
        np.testing.assert_array_equal(hm[om[g] : om[g + 1]], np.concatenate([hits[a], h2[b]]))
        np.testing.assert_array_equal(um[om[g] : om[g + 1]], np.concatenate([u[a], u2[b]]))


def test_allocation_sends_rays_to_the_large_faces():
    """In the furnace room with a statue, from the links' solution, the pilot's deviation
    and the faces' areas send the extra rays to the room's large faces: every room face
    gets more than its pilot, and more per face than the statue's faces on average."""
    scene = furnace("statue")
    r = solve(scene, direct_samples=0, final_rays=0)
    p = per_face(scene)
    pilot = np.full(scene.n_faces, 8)
    with RayScene(scene.mesh, threads=2) as rays:
        hits, _, u, _ = patch_hits(
            rays, scene.mesh, p, pilot, np.random.default_rng(0), coincident_of(scene)
        )
    sigma = ray_std(hits, pilot, u, r.B.mean(axis=1))
    weight = p.area * scene.reflectance.mean(axis=1) * sigma
    N = waterfill(weight, pilot, 2 * pilot.sum(), 8, GATHER_BOOST)
    room = scene.face_object[p.order[p.start]] == 0
    assert 0 < room.sum() < scene.n_faces
    assert (N[room] > 8).all(), N[room]
    assert N[room].mean() > 4 * N[~room].mean(), (N[room].mean(), N[~room].mean())
