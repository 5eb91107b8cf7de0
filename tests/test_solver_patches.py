"""Solver: gather patches (face clusters sharing final-gather rays and light samples)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_solver import furnace, parallel_squares
from test_solver_direct import shadow_scene

from harness.radiosity import direct
from harness.radiosity.direct import SALT, face_direct
from harness.radiosity.emitters import emitters_of, unoccluded_light
from harness.radiosity.patches import (
    COS_FLOOR,
    _cosine_rays,
    make_patches,
    patch_hits,
    patch_irradiance,
    patch_points,
    patch_weights,
)
from harness.radiosity.reference import gather_mean
from harness.radiosity.reference_direct import direct_light
from harness.radiosity.reference_rays import coincident_of, ray_counts
from harness.radiosity.solver import (
    DEFAULT_DIRECT_SAMPLES,
    DEFAULT_EPSILON,
    DEFAULT_FINAL_RAYS,
    DEFAULT_PATCH_CONE,
    DEFAULT_PATCH_SIZE,
    LINK_EPSILON_FLOOR,
    PATCH_EPSILON_END,
    patches_for,
    samples_for,
    solve,
)
from harness.radiosity.volume import build_nodes
from harness.rays import RayScene
from harness.sampling import paired_strata, triangle_points


def diagonal(nodes):
    return float(np.linalg.norm(nodes.box_hi[nodes.root] - nodes.box_lo[nodes.root]))


@pytest.mark.parametrize(("size", "cone"), [(0.05, 20.0), (0.2, 30.0), (0.0, 20.0)])
def test_patches_partition_the_faces(size, cone):
    """Every face lies in exactly one patch; a patch of several faces is a node within the
    size and the normal cone; size 0 leaves every face alone."""
    scene = furnace("statue")
    nodes = build_nodes(scene)
    p = make_patches(nodes, size * diagonal(nodes), cone)
    sizes = p.end - p.start
    assert sizes.sum() == scene.n_faces
    seen = np.zeros(scene.n_faces, int)
    for g in range(len(p.node)):
        faces = nodes.gorder[p.start[g] : p.end[g]]
        seen[faces] += 1
        assert (p.of_face[faces] == g).all()
        if len(faces) > 1:
            n = p.node[g]
            assert np.linalg.norm(nodes.box_hi[n] - nodes.box_lo[n]) <= size * diagonal(nodes)
            cos = nodes.normals[faces] @ p.normal[g]
            assert cos.min() >= np.cos(np.radians(cone)) - 1e-12
    assert (seen == 1).all()
    assert np.isclose(p.area.sum(), scene.areas.sum())
    if size == 0:
        assert len(p.node) == scene.n_faces
    else:
        assert len(p.node) < scene.n_faces / 2


def test_one_face_patches_are_the_per_face_mean():
    """With every face its own patch the reweighted estimate is the plain mean of the
    face's rays (``n̄ · u_r = 1``), the reference's per-face gather, on the same hits."""
    scene = furnace("statue")
    nodes = build_nodes(scene)
    p = make_patches(nodes, 0.0, 0.0)
    rng = np.random.default_rng(4)
    R = rng.random((scene.n_faces, 3))
    with RayScene(scene.mesh, threads=2) as rays:
        counts = ray_counts(p.area, 6)
        hits, offsets, u, _ = patch_hits(rays, scene.mesh, p, counts, rng, coincident_of(scene))
    H = np.zeros_like(R)
    w = np.zeros(scene.n_faces)
    patch_weights(offsets, u, p.start, p.end, p.order, scene.mesh.normals, w)
    patch_irradiance(hits, offsets, u, w, R, p.start, p.end, p.order, scene.mesh.normals, H)
    # patch g is face g here (patches ordered by their first face)
    assert (p.order[p.start] == np.arange(scene.n_faces)).all()
    ref = np.zeros_like(R)
    gather_mean(hits, offsets, R, ref)
    np.testing.assert_allclose(H, ref, rtol=1e-12, atol=1e-15)


def numpy_patch_points(tri, patches, g, st):
    """Independent test oracle of :func:`patch_points`: whole-array numpy steps."""
    n = st.shape[1]
    ca = patches.cum_area
    start, end = patches.start[g], patches.end[g]
    a0, a1 = ca[start], ca[end]
    t = (a0[:, None] + st[..., 0] * (a1 - a0)[:, None]).ravel()
    pos = np.searchsorted(ca, t, side="right") - 1
    pos = np.clip(pos, np.repeat(start, n), np.repeat(end - 1, n))
    fa = ca[pos + 1] - ca[pos]
    s0 = np.clip((t - ca[pos]) / np.where(fa > 0, fa, 1.0), 0.0, np.nextafter(1.0, 0.0))
    s0 = np.where(np.repeat(end - start == 1, n), st[..., 0].ravel(), s0)
    face = patches.order[pos]
    uv = np.stack([s0, st[..., 1].ravel()], -1)[:, None]
    return triangle_points(tri[face], uv)[:, 0], face


def numpy_cosine_rays(nb, uv, face_normals):
    """Independent test oracle of the patches' ray directions and weights: numpy steps."""
    ax = np.where(np.abs(nb[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(nb, ax)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(nb, e1)
    rad, phi = np.sqrt(uv[..., 0]), 2.0 * np.pi * uv[..., 1]
    up = np.sqrt(np.maximum(0.0, 1.0 - uv[..., 0]))
    dirs = (
        (rad * np.cos(phi))[..., None] * e1[:, None]
        + (rad * np.sin(phi))[..., None] * e2[:, None]
        + up[..., None] * nb[:, None]
    ).reshape(-1, 3)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    nbr = np.repeat(nb, uv.shape[1], axis=0)
    cos_b = np.einsum("ij,ij->i", dirs, nbr)
    u = nbr + (dirs - cos_b[:, None] * nbr) / np.maximum(cos_b, COS_FLOOR)[:, None]
    return dirs, u, np.einsum("ij,ij->i", dirs, face_normals) > 0.0


def test_patch_kernels_are_their_numpy_oracles():
    """The compiled patch points are the numpy steps' bit for bit (patches of one and of
    many faces); the rays' directions too, their weights to
    rounding (numpy's einsum adds the three products in another order)."""
    scene = furnace("statue")
    nodes = build_nodes(scene)
    p = make_patches(nodes, 0.05 * diagonal(nodes), 20.0)
    assert (p.end - p.start).max() > 2 and (p.end - p.start).min() == 1
    rng = np.random.default_rng(3)
    g = rng.permutation(len(p.node))[: len(p.node) // 2]
    st = paired_strata(rng, len(g), 7)
    tri = scene.mesh.triangles
    points, face = patch_points(tri, p, g, st)
    ref_points, ref_face = numpy_patch_points(tri, p, g, st)
    np.testing.assert_array_equal(face, ref_face)
    np.testing.assert_array_equal(points, ref_points)
    uv = paired_strata(rng, len(g), 7)
    nb = np.ascontiguousarray(p.normal[g])
    normals = scene.mesh.normals[face]
    rad, phi = np.sqrt(uv[..., 0]), 2.0 * np.pi * uv[..., 1]
    cs = np.stack([rad * np.cos(phi), rad * np.sin(phi)], -1)
    dirs, u, keep = np.empty((len(face), 3)), np.empty((len(face), 3)), np.empty(len(face), bool)
    _cosine_rays(nb, uv, cs, normals, COS_FLOOR, dirs, u, keep)
    ref_dirs, ref_u, ref_keep = numpy_cosine_rays(nb, uv, normals)
    np.testing.assert_array_equal(dirs, ref_dirs)
    np.testing.assert_allclose(u, ref_u, rtol=0, atol=1e-13 * np.abs(ref_u).max())
    assert (keep != ref_keep).sum() <= 1 and not keep.all()


def test_patch_form_factor():
    """Each square of the parallel pair is one patch: its rays leave area-uniform points
    of the whole square, so the receiver's faces get the square's form factor ``F`` (both
    triangles alike) within 3.5 standard errors of 4096 rays."""
    exact = 0.19982
    scene = parallel_squares(1)
    nodes = build_nodes(scene)
    p = make_patches(nodes, 2.0 * diagonal(nodes), 10.0)
    assert len(p.node) == 2
    B = scene.emission[:, :1].repeat(3, axis=1).astype(np.float64)
    with RayScene(scene.mesh, threads=2) as rays:
        counts = np.full(2, 4096)
        hits, offsets, u, _ = patch_hits(
            rays, scene.mesh, p, counts, np.random.default_rng(2), coincident_of(scene)
        )
    H = np.zeros_like(B)
    w = np.zeros(scene.n_faces)
    patch_weights(offsets, u, p.start, p.end, p.order, scene.mesh.normals, w)
    patch_irradiance(hits, offsets, u, w, B, p.start, p.end, p.order, scene.mesh.normals, H)
    lo, hi = scene.object_ranges[1]
    sigma = np.sqrt(exact * (1 - exact) / 4096)
    np.testing.assert_allclose(H[lo:hi, 0], exact, atol=3.5 * sigma)
    assert np.ptp(H[lo:hi, 0]) < 1e-12


def test_direct_one_face_patches_equal_the_reference_estimator(monkeypatch):
    """Per-face patches give the reference's direct estimator, sample for sample, before
    the extra samples in penumbra (``LIGHT_EXTRA = 0``). With them, the faces outside the
    penumbra keep that estimate, more shadow rays are cast, and the penumbra's faces are
    nearer a 1024-sample estimate than the reference's own 8 samples are (area-weighted)."""
    scene = shadow_scene()
    nodes = build_nodes(scene)
    p = make_patches(nodes, 0.0, 0.0)
    with RayScene(scene.mesh, threads=2) as rays:
        D, cast = face_direct(rays, scene, p, 8, 3, np.inf)
        monkeypatch.setattr(direct, "LIGHT_EXTRA", 0.0)
        D0, cast0 = face_direct(rays, scene, p, 8, 3, np.inf)
        rng = np.random.default_rng([3, SALT, 0])
        ref, _, ref_cast = direct_light(
            rays, scene, ray_counts(scene.areas, 8), rng, coincident_of(scene)
        )
        fine = direct_light(
            rays, scene, ray_counts(scene.areas, 1024), np.random.default_rng(9),
            coincident_of(scene),
        )[0]  # fmt: skip
    np.testing.assert_array_equal(D0, ref)
    assert cast0 == ref_cast
    changed = (D != ref).any(axis=1)
    assert 0 < changed.sum() < scene.n_faces and cast > ref_cast
    a = scene.areas[changed, None]
    err_new = (a * np.abs(D[changed] - fine[changed])).sum()
    err_ref = (a * np.abs(ref[changed] - fine[changed])).sum()
    assert err_new < 0.8 * err_ref, (err_new, err_ref)


def test_patch_direct_exact_where_unshadowed():
    """A receiver patch that sees the whole emitter: every face gets its own exact
    unoccluded irradiance at its centroid (the patch's visible share is 1)."""
    scene = parallel_squares(2)
    nodes = build_nodes(scene)
    p = make_patches(nodes, 2.0 * diagonal(nodes), 10.0)
    assert len(p.node) == 2
    with RayScene(scene.mesh, threads=2) as rays:
        D, _ = face_direct(rays, scene, p, 16, 0, np.inf)
    lo, hi = scene.object_ranges[1]
    m = scene.mesh
    L = emitters_of(scene)
    faces = np.arange(lo, hi)
    U = np.empty((len(faces), 3))
    unoccluded_light(L, m.centroids[faces], m.normals[faces], faces, U)
    np.testing.assert_allclose(D[lo:hi], U, rtol=1e-12)
    assert np.ptp(U[:, 0]) > 1e-3  # the faces differ: each takes its own


def test_samples_follow_epsilon():
    """The default epsilon gives the default rays and light samples; a tighter epsilon
    never fewer, ``∝ ε^(-1/2)`` within the limits."""
    assert samples_for(DEFAULT_EPSILON) == (DEFAULT_FINAL_RAYS, DEFAULT_DIRECT_SAMPLES)
    eps = [1e-2, 1e-3, 1e-4, 3e-5, 1e-5, 1e-7, 1e-9]
    got = [samples_for(e) for e in eps]
    assert all(a[0] <= b[0] and a[1] <= b[1] for a, b in itertools.pairwise(got))
    assert samples_for(1e-6) == (160, 160)
    assert samples_for(1e-9) == (512, 512)  # 1,600 and 1,600, clamped
    assert samples_for(1e-5) == (round(16 * 10**0.5), round(16 * 10**0.5))


def test_links_stop_at_the_floor_under_the_converged_gather():
    """Under the converged final ray gather the links refine at ``LINK_EPSILON_FLOOR`` at
    most: below it the links and the answer are those of the floor (with the light through
    the links, nothing else follows epsilon); the links alone and a fixed number of passes
    refine at epsilon, and so do the links of an explicit ``link_epsilon``. The premise:
    the gather's fixed point does not depend on the links (a looser or a finer epsilon's
    links give the same answer within the gather's tolerance)."""
    scene = shadow_scene()
    kw = {"final_rays": 8, "direct_samples": 0}
    loose = solve(scene, epsilon=10 * LINK_EPSILON_FLOOR, **kw)
    floor = solve(scene, epsilon=LINK_EPSILON_FLOOR, **kw)
    below = solve(scene, epsilon=LINK_EPSILON_FLOOR / 100, **kw)
    assert below.stats["link_epsilon"] == LINK_EPSILON_FLOOR
    assert below.stats["links"] == floor.stats["links"] > loose.stats["links"]
    np.testing.assert_array_equal(below.B, floor.B)
    scale = np.abs(floor.B).max()
    assert np.abs(loose.B - floor.B).max() < 1e-3 * scale
    finer = solve(scene, epsilon=LINK_EPSILON_FLOOR / 100, link_epsilon=1e-5, **kw)
    assert finer.stats["link_epsilon"] == 1e-5
    assert finer.stats["links"] > floor.stats["links"]
    assert np.abs(finer.B - floor.B).max() < 1e-3 * scale
    alone = solve(scene, epsilon=LINK_EPSILON_FLOOR / 100, final_rays=0, direct_samples=0)
    passes = solve(scene, epsilon=LINK_EPSILON_FLOOR / 100, final_passes=2, **kw)
    assert alone.stats["link_epsilon"] == passes.stats["link_epsilon"] == LINK_EPSILON_FLOOR / 100


def test_patch_solve_thread_invariant():
    """Patches change nothing about determinism: one and two ray threads, the same B
    (the shadow scene: light-sampled direct light and final gather both on patches)."""
    scene = shadow_scene()
    a = solve(scene, threads=1, final_rays=8, patch_size=0.5, patch_cone=10.0)
    b = solve(scene, threads=2, final_rays=8, patch_size=0.5, patch_cone=10.0)
    assert a.stats["patches"] < scene.n_faces / 2 and a.stats["direct_samples"] > 0
    np.testing.assert_array_equal(a.B, b.B)


def test_patches_follow_epsilon():
    """The default epsilon and looser keep the default patches; tighter, size and cone
    shrink as ``ε^(1/2)``, and at ``PATCH_EPSILON_END`` and below every face is its own
    patch. On a curved scene each tighter epsilon's patches refine the looser one's (never
    fewer), down to one per face."""
    assert patches_for(DEFAULT_EPSILON) == (DEFAULT_PATCH_SIZE, DEFAULT_PATCH_CONE)
    assert patches_for(1e-2) == patches_for(DEFAULT_EPSILON)
    assert np.allclose(patches_for(1e-6), (DEFAULT_PATCH_SIZE / 10, DEFAULT_PATCH_CONE / 10))
    assert patches_for(PATCH_EPSILON_END) == patches_for(1e-9) == (0.0, 0.0)
    scene = furnace("statue")
    nodes = build_nodes(scene)
    counts = []
    for e in [1e-2, DEFAULT_EPSILON, 1e-5, 1e-6, PATCH_EPSILON_END]:
        size, cone = patches_for(e)
        counts.append(len(make_patches(nodes, size * diagonal(nodes), cone).node))
    assert counts[0] == counts[1] < scene.n_faces, counts
    assert all(a <= b for a, b in itertools.pairwise(counts))
    assert counts[2] > counts[1] and counts[-1] == scene.n_faces


def test_tight_epsilon_is_the_per_face_gather():
    """At ``PATCH_EPSILON_END`` the solve is the per-face gather (``patch_size=0``), bit for
    bit; at the default epsilon it is the solve with the default patches, and explicit
    patches override the law (the shadow scene: light-sampled direct light and gather)."""
    scene = shadow_scene()
    kw = {"final_rays": 8, "direct_samples": 4}
    tight = solve(scene, epsilon=PATCH_EPSILON_END, **kw)
    per_face = solve(scene, epsilon=PATCH_EPSILON_END, patch_size=0.0, **kw)
    assert tight.stats["patches"] == scene.n_faces and tight.stats["patch_size"] == 0.0
    np.testing.assert_array_equal(tight.B, per_face.B)
    default = solve(scene, **kw)
    fixed = solve(scene, patch_size=DEFAULT_PATCH_SIZE, patch_cone=DEFAULT_PATCH_CONE, **kw)
    assert default.stats["patches"] == fixed.stats["patches"]
    np.testing.assert_array_equal(default.B, fixed.B)
    wide = solve(scene, epsilon=PATCH_EPSILON_END, patch_size=0.5, patch_cone=10.0, **kw)
    assert wide.stats["patches"] < scene.n_faces / 2
