"""Face cluster radiosity solver: furnace, analytic form factors, energy, reciprocity, stress."""

from __future__ import annotations

import numpy as np
import pytest

from harness.errors import HarnessError
from harness.mesh import from_arrays
from harness.procedural import grid, sphere
from harness.radiosity.pushpull import flux_share
from harness.radiosity.reference import hit_fractions, reference_solve, trace_scene
from harness.radiosity.scene import SceneObject, load_scene, make_scene, room, transform_mesh
from harness.radiosity.solver import DEFAULT_EPSILON, solve


def obj(name, mesh, rho=0.0, emit=0.0):
    return SceneObject(name, mesh, np.full(3, float(rho)), np.full(3, float(emit)))


def square(n=2, z=0.0, flip=False, rotate=None, translate=None):
    """Unit square [0,1]² at height z facing +z (or -z with flip), n×n quads."""
    m = grid(n, n, 1.0, normalise=False)
    return transform_mesh(m, 1.0, rotate, np.array([0.0, 0.0, z]) + (translate or 0.0), flip=flip)


def received(scene, result, k):
    """Flux into object k."""
    lo, hi = scene.object_ranges[k]
    return float((result.H[lo:hi, 0] * scene.areas[lo:hi]).sum())


def escaped_fraction(scene, rays=4096, seed=1):
    """(F,) fraction of each face's rays that escape or end on a back side (independent rays)."""
    hits, _ = trace_scene(scene, rays, seed)
    frac = hit_fractions(hits, np.zeros(scene.n_faces, np.int64), 1)
    return frac[:, 1] + frac[:, 2]


def assert_energy(scene, result, closed, rtol=0.01, links=True):
    """Emitted = absorbed at front sides (+ escaped or absorbed at back sides, open scenes),
    for the result and, with the final ray gather and ``links``, for the links' solution
    before it.

    A room lit by a one-sided panel is open in this sense: light reaching the panel's
    back is absorbed there (0.7-2% of the power in the rooms below).
    """
    emitted = result.stats["emitted"][0]
    lost = 0.0 if closed else escaped_fraction(scene)
    pairs = [(result.B, result.H)]
    if links and result.B_links is not None:
        pairs.append((result.B_links, result.H_links))
    for B, H in pairs:
        absorbed = float((scene.areas * (1.0 - scene.reflectance[:, 0]) * H[:, 0]).sum())
        escaped = float((scene.areas * B[:, 0] * lost).sum())
        np.testing.assert_allclose(absorbed + escaped, emitted, rtol=rtol)


E_RGB = np.array([1.0, 2.0, 3.0])
RHO_RGB = np.array([0.5, 0.6, 0.7])


def furnace(kind):
    """Closed scenes with uniform E = (1, 2, 3) and ρ = (0.5, 0.6, 0.7): B = (2, 5, 10)."""
    if kind == "box":  # the 2 × 1 × 3 box of issue 16, 768 faces
        meshes = [room((2.0, 1.0, 3.0), 8)]
    elif kind == "sphere":  # inside of a sphere, 1280 faces
        meshes = [transform_mesh(sphere(3, 1.0, normalise=False), flip=True)]
    else:  # a closed room holding a procedural statue: a bumpy sphere over a box (no contact)
        ball = sphere(3, 0.5, normalise=False)
        v = ball.vertices * (1.0 + 0.25 * np.sin(5 * ball.vertices[:, [0]] / 0.5) ** 2)
        statue = from_arrays(
            v + np.array([1.0, 1.0, 1.2]), ball.faces, name="statue", normalise=False
        )
        pedestal = transform_mesh(room((1.0, 1.0, 1.0), 2), 0.4, None, np.array([0.8, 0.8, 0.05]))
        pedestal = transform_mesh(pedestal, 1.0, flip=True)  # outward, 0.05 above the floor
        meshes = [room((2.0, 2.0, 2.0), 6), statue, pedestal]
    objs = [SceneObject(f"o{i}", m, RHO_RGB, E_RGB) for i, m in enumerate(meshes)]
    return make_scene(objs)


@pytest.mark.parametrize("kind", ["box", "sphere", "statue"])
@pytest.mark.parametrize(("eps", "rtol"), [(DEFAULT_EPSILON, 0.01), (1e-5, 0.002)])
def test_furnace_every_face(kind, eps, rtol):
    """Closed scene, uniform E and ρ, the defaults: B = E/(1 − ρ) at every face, within 1% at
    the default epsilon and 0.2% at 1e-5, the closed room with a statue included.

    Every face emits, so the direct light is not light-sampled (:func:`light_sampled`),
    and the final ray gather, iterated to convergence on rays that all end on front faces,
    has the exact solution as its fixed point: what is left is its tolerance. Measured worst
    face (blue): 0.02% in the statue room at both epsilons, where the links alone are off
    by 23% / 26% and one pass of the gather by 10% / 3% (test_statue_furnace_one_pass)."""
    scene = furnace(kind)
    r = solve(scene, epsilon=eps)
    assert r.stats["direct_samples"] == 0 and r.stats["final_passes_made"] > 1
    mean = (scene.areas[:, None] * r.B).sum(axis=0) / scene.areas.sum()
    np.testing.assert_allclose(mean, E_RGB / (1 - RHO_RGB), rtol=0.01)
    np.testing.assert_allclose(r.B, np.broadcast_to(E_RGB / (1 - RHO_RGB), r.B.shape), rtol=rtol)
    assert r.stats["converged"]


@pytest.mark.parametrize(("eps", "rtol"), [(DEFAULT_EPSILON, 0.01), (1e-5, 0.002)])
def test_furnace_pair_gather(eps, rtol):
    """The box furnace with the final gather of 4 pairs from the linked sources instead of
    the ray gather: B = E/(1 − ρ) at every face.

    Measured worst face (blue, the largest ρ) of the links alone: 15.2% at the default
    epsilon, 6.5% at 1e-5 (light sampling is off in a furnace); the closed room with a
    statue reaches only 9.3% with the pair gather (partly visible sources sampled by 4
    pairs per face and link)."""
    scene = furnace("box")
    r = solve(scene, epsilon=eps, gather_samples=4, final_rays=0)
    np.testing.assert_allclose(r.B, np.broadcast_to(E_RGB / (1 - RHO_RGB), r.B.shape), rtol=rtol)
    assert_energy(scene, r, closed=True, rtol=0.005)
    assert r.stats["converged"]


@pytest.mark.parametrize("leaf", ["thesis", "balance"])
def test_furnace_without_gather(leaf):
    """The hierarchical solution alone (no final gather) keeps every face and the energy."""
    scene = make_scene([obj("box", room((1.0, 1.0, 1.0), 2), rho=0.5, emit=1.0)])
    r = solve(scene, epsilon=1e-5, visibility_rays=256, leaf=leaf, gather_samples=0)
    np.testing.assert_allclose(r.B, 2.0, rtol=0.01)
    assert_energy(scene, r, closed=True, rtol=0.005)


def parallel_squares(n=2):
    return make_scene([obj("a", square(n), emit=1.0), obj("b", square(n, z=1.0, flip=True))])


def perpendicular_squares(n=2):
    # b: rotated about x by 90° (x in [0,1], z in [0,1], y = 0) and flipped to face +y.
    b = square(n, flip=True, rotate=np.array([90.0, 0.0, 0.0]))
    return make_scene([obj("a", square(n), emit=1.0), obj("b", b)])


@pytest.mark.parametrize(
    ("make", "exact"), [(parallel_squares, 0.19982), (perpendicular_squares, 0.20004)]
)
def test_form_factor_closed_form(make, exact):
    """Transfer between unit squares matches the closed form to 1.5% at a tight epsilon
    (through links: the direct light at the faces is off)."""
    scene = make(2)
    np.testing.assert_allclose(scene.areas[: len(scene.areas) // 2].sum(), 1.0)
    r = solve(scene, epsilon=1e-6, visibility_rays=128, direct_samples=0, final_rays=0)
    F = received(scene, r, 1) / 1.0
    np.testing.assert_allclose(F, exact, rtol=0.015)


def test_perpendicular_orientation():
    """The emitter's back side emits nothing (faces are one-sided)."""
    b = square(2, rotate=np.array([90.0, 0.0, 0.0]))  # faces -y: away from the emitter's square
    scene = make_scene([obj("a", square(2), emit=1.0), obj("b", b)])
    r = solve(scene, epsilon=1e-5, visibility_rays=32, direct_samples=0)
    assert received(scene, r, 1) == 0.0
    # At the faces: Lambert's formula on the emitter clipped to the receiver's half-space,
    # here the shared edge (rounding: 1e-18).
    r = solve(scene, epsilon=1e-5, visibility_rays=32)
    assert received(scene, r, 1) < 1e-15


def test_reciprocity():
    """A_a F_ab = A_b F_ba for a small offset, tilted pair of squares (through links)."""
    a = square(2)
    b = square(2, z=0.7, flip=True, rotate=np.array([20.0, 0.0, 30.0]), translate=[0.4, 0.2, 0])
    b = transform_mesh(b, 0.6)
    f = []
    for emit in ((1.0, 0.0), (0.0, 1.0)):
        scene = make_scene([obj("a", a, emit=emit[0]), obj("b", b, emit=emit[1])])
        r = solve(scene, epsilon=1e-5, visibility_rays=64, direct_samples=0, final_rays=0)
        f.append(received(scene, r, 1 - int(emit[1] > 0)))
    assert f[0] > 0
    np.testing.assert_allclose(f[0], f[1], rtol=0.02)


@pytest.mark.parametrize("make", [parallel_squares, perpendicular_squares])
def test_energy_open_scene(make):
    """Open scene: emitted = absorbed + escaped (escape measured by independent rays)."""
    scene = make(3)
    scene = make_scene(
        [SceneObject(o.name, o.mesh, np.full(3, 0.6), o.emission) for o in scene.objects]
    )
    r = solve(scene, epsilon=1e-5, visibility_rays=64)
    assert_energy(scene, r, closed=False)


def room_with_sphere(scale=1.0, subdivisions=3):
    walls = transform_mesh(room((2.0, 2.0, 2.0), subdivisions), scale)
    ball = transform_mesh(
        sphere(2, 0.4, normalise=False), scale, None, scale * np.array([1, 1, 0.6])
    )
    light = transform_mesh(
        square(1, z=1.99, flip=True, translate=[0.5, 0.5, 0]), scale
    )  # 1 x 1 light facing down
    return make_scene(
        [obj("walls", walls, rho=0.6), obj("ball", ball, rho=0.7), obj("light", light, emit=5.0)]
    )


@pytest.fixture(scope="module")
def room_scene():
    return room_with_sphere()


@pytest.fixture(scope="module")
def room_reference(room_scene):
    return reference_solve(room_scene, rays_per_face=256, seed=0)


def l1_error(scene, B, ref):
    w = scene.areas / scene.areas.sum()
    return float((w * np.abs(B[:, 0] - ref.B[:, 0])).sum() / (w * ref.B[:, 0]).sum())


def test_error_and_nodes_fall_with_epsilon(room_scene, room_reference):
    """Tighter epsilon (the links refined at it, not at ``LINK_EPSILON_FLOOR``): smaller
    error of the links' solution against the reference, more nodes touched; loose epsilon
    touches far fewer nodes than exist; energy balance to 1% at 3e-3 and 1e-4. The default
    final ray gather is closer to the reference than the links alone at every epsilon
    (and, converged on its rays, nearly independent of it).

    Measured before the direct light at the faces (absorbed + escaped over emitted): 91.8%
    at 3e-2 (411 links), 100.4% at 3e-3, 99.8% at 1e-4. With visible projected areas from
    SUPA, the lower bound, the curved sphere's clusters lost what reached their faces from
    behind their mean planes: 85.8%, 98.4%, 99.7%. What is left at 3e-2 shrinks with
    samples per link (98.4% with 128): the point kernel ``1/(π r²)`` of clusters that meet
    at an edge is heavy-tailed, and a few samples mostly miss its tail."""
    out = []
    for eps, kept in ((3e-2, 0.1), (3e-3, 0.01), (1e-4, 0.01)):
        r = solve(room_scene, epsilon=eps, visibility_rays=32, leaf="balance", link_epsilon=eps)
        links = l1_error(room_scene, r.B_links, room_reference)
        final = l1_error(room_scene, r.B, room_reference)
        assert final < links, (eps, final, links)
        out.append((links, r.stats["nodes_touched"]))
        assert_energy(room_scene, r, closed=False, rtol=kept)
    errors, touched = zip(*out, strict=True)
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.05
    assert touched[0] < touched[1] < touched[2]
    assert touched[0] < 0.25 * r.stats["nodes"]
    hist = r.history
    assert list(hist.columns[:4]) == ["iteration", "links", "links_made", "nodes_touched"]
    assert (np.diff(hist["nodes_touched"]) >= 0).all()


def empty_room():
    light = transform_mesh(square(2, z=1.99, flip=True), 0.5, None, np.array([0.75, 0.75, 0.0]))
    return make_scene(
        [obj("walls", room((2.0, 2.0, 2.0), 6), rho=0.6), obj("light", light, emit=5.0)]
    )


@pytest.mark.parametrize("eps", [1e-3, DEFAULT_EPSILON])
def test_energy_empty_room(eps):
    """Room of flat walls at 16 samples per link: absorbed + absorbed at the light's back
    = emitted, to 1%.

    Pins the independent oracle and transfer samples: with one sample set a link is
    kept when its samples happen to lie far apart, and the kept transfers are biased low
    (measured: 94.0% kept at 1e-3, 97.3% at 3e-4; with independent sets 98.6%, 99.2%,
    not counting the 0.74% that reaches the light's back). Now 99.3% and 99.9% with it.
    """
    scene = empty_room()
    r = solve(scene, epsilon=eps, visibility_rays=16)
    assert_energy(scene, r, closed=False)


@pytest.mark.parametrize("seed", [2, 5])
def test_energy_cornell_seeds(seed):
    """Cornell scene (a sphere resting on the floor) at the defaults: absorbed + escaped =
    emitted to 1%, at the two seeds of 0-5 that were furthest off (all six measured in
    the README, Known limits), for the final ray gather's solution and for the links alone.

    The near-contact links' 16-sample transfers are heavy-tailed; the links whose oracle
    samples predict a noisy transfer get more samples (max_samples). Measured without that:
    97.5-99.5% over seeds 0-5 (102.3% at seed 0 before the tie-robust hierarchy); with it
    99.2-100.5%. Under the converged final ray gather (the default) no link is resampled,
    so the links that only start it are not checked there (98.1% at seed 2).
    """
    scene = load_scene("configs/scenes/cornell.toml")
    r = solve(scene, seed=seed)
    assert r.stats["max_samples"] == r.stats["visibility_rays"]
    assert_energy(scene, r, closed=False, links=False)
    links = solve(scene, seed=seed, final_rays=0)
    assert links.stats["max_samples"] > links.stats["visibility_rays"]
    assert_energy(scene, links, closed=False)


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scale_invariance(scale):
    """The same scene in millimetres or kilometres: the same radiosity."""
    r1 = solve(room_with_sphere(1.0, 2), epsilon=1e-3, visibility_rays=16, leaf="balance")
    rs = solve(room_with_sphere(scale, 2), epsilon=1e-3, visibility_rays=16, leaf="balance")
    np.testing.assert_allclose(rs.B, r1.B, rtol=1e-3, atol=1e-6 * r1.B.max())


def stress_scene(kind):
    base = room((1.0, 1.0, 1.0), 2)
    light = transform_mesh(square(1, flip=True), 0.3, None, np.array([0.35, 0.35, 0.99]))
    if kind == "grazing":
        # A light standing vertically on the floor, its plane perpendicular to the floor.
        light = transform_mesh(square(1), 0.4, np.array([90.0, 0.0, 0.0]), np.array([0.3, 0.5, 0]))
        extra = []
    elif kind == "coincident":
        sq = transform_mesh(square(2), 0.4, None, np.array([0.3, 0.3, 1e-9]))
        extra = [obj("s1", sq, rho=0.5), obj("s2", sq, rho=0.3)]
    elif kind == "touching":
        box = transform_mesh(room((1.0, 1.0, 1.0), 1), 0.3, None, np.array([0.2, 0.2, 0.0]))
        box = transform_mesh(box, 1.0, flip=True)  # faces outward, resting on the floor
        extra = [obj("box", box, rho=0.5)]
    elif kind == "thin_small":
        sliver = [[0.2, 0.2, 0.3], [0.8, 0.2, 0.3], [0.5, 0.2 + 1e-7, 0.3], [0.5, 0.5, 0.5]]
        tiny = [[0.6, 0.6, 0.2], [0.6 + 1e-6, 0.6, 0.2], [0.6, 0.6 + 1e-6, 0.2]]
        v = np.array([*sliver, *tiny])
        f = np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [4, 5, 6]])
        extra = [obj("slivers", from_arrays(v, f, normalise=False), rho=0.5)]
    else:
        raise ValueError(kind)
    return make_scene([obj("room", base, rho=0.5), obj("light", light, emit=3.0), *extra])


@pytest.mark.parametrize(
    ("kind", "rtol"),
    [("grazing", 0.01), ("coincident", 0.01), ("touching", 0.01), ("thin_small", 0.01)],
)
def test_numerical_stress(kind, rtol):
    """No NaN, no negative radiosity, and power balance kept on awkward geometry.

    Coincident squares (1e-9 above the floor, below float32 resolution) and a box resting
    on the floor: the coincidence rule (the later object lies on top; hits within the
    re-cast step of a ray's end do not count) gives the light to exactly one of them, and
    the escape rays resolve coincident hits by the same rule. Measured at epsilon 1e-4,
    32 samples: 99.7% (coincident; 90% before the rule), 99.6% (touching), 99.15%
    (grazing), 99.6% (slivers, whose two slanted faces are the front and back of one
    sheet). The links refine at 1e-4 too (``link_epsilon``), so the balance of both
    solutions, the links' and the final gather's, is checked at it.
    """
    scene = stress_scene(kind)
    r = solve(scene, epsilon=1e-4, visibility_rays=32, leaf="balance", link_epsilon=1e-4)
    assert np.isfinite(r.B).all() and np.isfinite(r.H).all()
    assert (r.B >= 0).all() and (r.H >= 0).all()
    assert_energy(scene, r, closed=False, rtol=rtol)


@pytest.mark.parametrize(("eps", "rtol"), [(3e-3, 0.02), (1e-4, 0.01)])
def test_curved_receiver_takes_its_light(eps, rtol):
    """A sphere (1280 faces, radius 0.3) 1 above a small square light: it receives what the
    reference's exact direct light says (0.4% from the analytic (R/d)² form factor).

    Measured: 100.5% at 3e-3, 99.7% at 1e-4 (159 and 1114 links); with SUPA as the
    receiver's projected area 96.3%, 99.5%: the coarse clusters of a sphere have a small
    ``S``, and light reaching their faces from behind their mean planes was lost.
    """
    light = transform_mesh(square(2), 0.2, None, np.array([-0.1, -0.1, 0.0]))
    ball = transform_mesh(sphere(3, 0.3, normalise=False), 1.0, None, np.array([0.0, 0.0, 1.0]))
    scene = make_scene([obj("light", light, emit=1.0), obj("ball", ball)])
    ref = reference_solve(scene, rays_per_face=16, seed=0)
    lo, hi = scene.object_ranges[1]
    exact = float((ref.gathered[lo:hi, 0] * scene.areas[lo:hi]).sum())
    np.testing.assert_allclose(exact, 0.04 * 0.3**2 * 0.99, rtol=0.01)
    r = solve(scene, epsilon=eps, visibility_rays=16, direct_samples=0, final_rays=0)  # links
    np.testing.assert_allclose(received(scene, r, 1), exact, rtol=rtol)


def test_flux_share_conserves():
    """Parts share a node's flux exactly, whether the vector covers it or not."""
    w = np.array([0.0, 0.2, 0.5, 0.3])
    area = np.array([1.0, 2.0, 0.5, 0.5])
    for phi in (0.4, 1.0, 3.0):
        parts = [
            flux_share(phi, wi, w.sum(), ai, area.sum()) for wi, ai in zip(w, area, strict=True)
        ]
        np.testing.assert_allclose(sum(parts), phi)
        assert min(parts) >= 0.0
        if phi <= w.sum():
            np.testing.assert_allclose(parts, phi * w / w.sum())
    assert flux_share(0.0, 0.5, 1.0, 1.0, 2.0) == 0.0


def test_coincident_one_takes_the_light():
    """Of two identical squares 1e-9 above the floor, the later object takes all the light,
    the earlier one none, and the pair gets what one square alone would (sample noise);
    through links."""
    scene = stress_scene("coincident")
    r = solve(
        scene, epsilon=1e-4, visibility_rays=32, leaf="balance", direct_samples=0, final_rays=0
    )
    assert received(scene, r, 2) == 0.0
    alone = make_scene([*stress_scene("coincident").objects[:2], scene.objects[3]])
    ra = solve(
        alone, epsilon=1e-4, visibility_rays=32, leaf="balance", direct_samples=0, final_rays=0
    )
    assert received(scene, r, 3) > 0
    np.testing.assert_allclose(received(scene, r, 3), received(alone, ra, 2), rtol=0.03)


def test_deterministic():
    """Identical results across runs and thread counts."""
    scene = parallel_squares(2)
    a = solve(scene, epsilon=1e-4, visibility_rays=16, threads=1)
    b = solve(scene, epsilon=1e-4, visibility_rays=16, threads=2)
    np.testing.assert_array_equal(a.B, b.B)


def test_bad_options():
    scene = parallel_squares(1)
    with pytest.raises(HarnessError, match="norm must be one of"):
        solve(scene, norm="L3")
    with pytest.raises(HarnessError, match=r"^solve: epsilon must be a positive"):
        solve(scene, epsilon=0.0)
    with pytest.raises(HarnessError, match="leaf must be one of"):
        solve(scene, leaf="vpa")
    with pytest.raises(HarnessError, match="link_epsilon must be a positive"):
        solve(scene, link_epsilon=-1.0)
