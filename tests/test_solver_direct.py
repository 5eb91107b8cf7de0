"""Solver: direct light at the faces (shadows per face) and the energy guard (loose L∞)."""

from __future__ import annotations

import numpy as np
from test_solver import assert_energy, empty_room, obj, square

from harness.radiosity.reference import reference_solve
from harness.radiosity.scene import make_scene, transform_mesh
from harness.radiosity.solver import solve


def shadow_scene():
    """A light over an 8 × 8 floor with an opaque square between them: only the floor
    reflects (ρ = 0.5) and it does not see itself, so ``B_f = ρ D_f`` exactly."""
    light = square(1, z=2.0, flip=True, translate=[0.0, 0.0, 0.0])
    blocker = transform_mesh(square(1, z=1.0), 0.4, None, np.array([0.3, 0.3, 0.0]))
    floor = transform_mesh(square(8), 2.0, None, np.array([-0.5, -0.5, 0.0]))
    return make_scene(
        [obj("light", light, emit=1.0), obj("blocker", blocker), obj("floor", floor, rho=0.5)]
    )


def floor_l1(scene, B, ref):
    lo, hi = scene.object_ranges[2]
    a = scene.areas[lo:hi]
    return float((a * np.abs(B[lo:hi, 0] - ref[lo:hi, 0])).sum() / (a * ref[lo:hi, 0]).sum())


def test_direct_light_resolves_a_shadow_per_face():
    """The floor's faces around a shadow at a coarse epsilon: within 2.5% of the reference
    (L1 over the floor) with the direct light at the faces, at most half the error of the
    clusters' vector sharing of it through links, which blurs the shadow over each leaf.

    Measured: 1.6% (43 links) against 5.2% (136 links); at 1e-4 1.5% against 1.3% (links
    refined to the shadow's edge); 4 light samples per face instead of 16: 3.5%, 3.2%."""
    scene = shadow_scene()
    ref = reference_solve(scene, rays_per_face=16, light_samples=256, seed=0).B
    # 32 pilot rays and 16 light samples per patch (samples_for(3e-3) would give 4 and 4)
    at_faces = solve(scene, epsilon=3e-3, visibility_rays=16, direct_samples=16, final_rays=32)
    links = solve(scene, epsilon=3e-3, visibility_rays=16, direct_samples=0, final_rays=32)
    e_faces, e_links = floor_l1(scene, at_faces.B, ref), floor_l1(scene, links.B, ref)
    assert e_faces < 0.025
    assert e_faces < 0.5 * e_links
    assert_energy(scene, at_faces, closed=False)


def test_loose_linf_keeps_the_power():
    """L∞ at ε = 3 allows each receiver a flux error above the room's whole
    interreflection; without the energy guard the walls' self-interaction stayed
    unexpanded (``F̲_int = 0``) and 42% of the power was kept. Now within 5%; L2 alike."""
    scene = empty_room()
    for norm in ("Linf", "L2"):
        r = solve(scene, norm=norm, epsilon=3.0)
        assert r.stats["links"] > 100
        assert_energy(scene, r, closed=False, rtol=0.05)
