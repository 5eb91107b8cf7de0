"""The embreex ray backend: hits, distances, threading, and the multi-hit hygiene."""

from __future__ import annotations

import numpy as np
import pytest

from harness.mesh import from_arrays
from harness.procedural import crinkled_sheet, grid, pipe_fitting, sawtooth_sheet, sphere
from harness.rays import (
    RayScene,
    launch_distance,
    multi_hit,
    normal_offset,
    offset_origins,
    ray_epsilon,
    step_distance,
)


def _square(z: float, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    h = size / 2
    v = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def _stack(zs: list[float]):
    """Horizontal unit squares (two triangles each) at the given heights, not normalised."""
    vs, fs = [], []
    for k, z in enumerate(zs):
        v, f = _square(z)
        vs.append(v)
        fs.append(f + 4 * k)
    return from_arrays(np.concatenate(vs), np.concatenate(fs), name="stack", normalise=False)


def test_intersect_hit_distance_miss_and_tfar():
    mesh = _stack([0.0])
    with RayScene(mesh) as scene:
        o = np.array([[0.1, 0.2, 1.0], [0.1, 0.2, 1.0], [3.0, 0.0, 1.0], [0.1, 0.2, 1.0]])
        d = np.array([[0, 0, -1.0], [0, 0, 1.0], [0, 0, -1.0], [0, 0, -1.0]])
        face, t = scene.intersect(o, d, tfar=np.array([10, 10, 10, 0.5]))
        assert scene.rays_cast == 4
    assert face[0] in (0, 1)
    np.testing.assert_allclose(t[0], 1.0, rtol=1e-6)
    np.testing.assert_array_equal(face[1:], [-1, -1, -1])
    assert np.isinf(t[1:]).all()


def test_thread_count_does_not_change_hits():
    mesh = sphere(4)
    rng = np.random.default_rng(1)
    o = rng.uniform(-0.25, 0.25, (50_000, 3))  # inside the radius-0.5 sphere
    d = rng.standard_normal((50_000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with RayScene(mesh, threads=1) as s1, RayScene(mesh, threads=2) as s2:
        f1, t1 = s1.intersect(o, d)
        f2, t2 = s2.intersect(o, d)
    assert (f1 >= 0).all()  # every ray from inside a closed sphere hits it
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(t1, t2)


def test_rays_leaving_a_convex_surface_do_not_hit_their_own_face():
    mesh = sphere(3)
    with RayScene(mesh) as scene:
        hits, _, n, capped = multi_hit(
            scene, mesh.centroids, mesh.normals, np.arange(mesh.n_faces),
            launch_distance(mesh), step_distance(mesh),
        )  # fmt: skip
    assert (n == 0).all() and not capped.any()
    assert (hits == -1).all()


def test_multi_hit_lists_every_surface_in_order():
    mesh = _stack([0.0, 0.1, 0.2, 0.3])
    p = np.array([[0.05, 0.07, -1.0]])
    with RayScene(mesh) as scene:
        hits, dist, n, _ = multi_hit(scene, p, [0, 0, 1.0], -1, 0.0, step_distance(mesh))
    assert n[0] == 4
    np.testing.assert_array_equal(hits[0, :4] // 2, [0, 1, 2, 3])
    np.testing.assert_allclose(dist[0, :4], [1.0, 1.1, 1.2, 1.3], rtol=1e-6)


def test_recast_step_does_not_skip_closely_stacked_surfaces():
    """Trap: surfaces 6e-7 apart (seen on the Buddha); a 2e-6·diagonal step skipped them."""
    gap = 6e-7
    mesh = _stack([0.0, gap, 0.3])
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.45, 0.45, (2000, 2)), np.full(2000, -0.5)])
    with RayScene(mesh) as scene:
        hits, _, n, _ = multi_hit(scene, p, [0, 0, 1.0], -1, 0.0, step_distance(mesh))
        assert step_distance(mesh) < gap
        np.testing.assert_array_equal(n, 3)
        np.testing.assert_array_equal(hits[:, :3] // 2, np.tile([0, 1, 2], (2000, 1)))
        # the step the trap describes does skip the second sheet on some rays
        coarse = 2e-6 * np.sqrt(2.0 + 0.3**2)
        _, _, n_coarse, _ = multi_hit(scene, p, [0, 0, 1.0], -1, 0.0, coarse)
    assert (n_coarse < 3).any()


def test_walk_is_cut_off_after_max_casts():
    mesh = _stack([0.1 * k for k in range(8)])
    p = np.array([[0.05, 0.07, -1.0]])
    with RayScene(mesh) as scene:
        _, _, n, capped = multi_hit(
            scene, p, [0, 0, 1.0], -1, 0.0, step_distance(mesh), max_casts=3
        )
    assert n[0] == 3 and capped[0]


@pytest.mark.parametrize("scale", [1e-4, 1e4])
def test_launch_and_step_are_scale_free_on_normalised_meshes(scale):
    base = grid(4, 4, bumps=0.01)
    scaled = from_arrays(base.vertices * scale + 1e5, base.faces)
    np.testing.assert_allclose(launch_distance(scaled), launch_distance(base), rtol=1e-6)
    np.testing.assert_allclose(step_distance(scaled), step_distance(base), rtol=1e-6)
    np.testing.assert_allclose(normal_offset(scaled), normal_offset(base), rtol=1e-6)


def _face_rays(mesh, rng, per_face: int, cos_min: float = 1e-6):
    """Rays from uniform points on every face, half into the front hemisphere and half into
    the back, with |n·w| from ``cos_min`` (grazing) to 1."""
    f = np.repeat(np.arange(mesh.n_faces), per_face)
    u, v = rng.random((2, len(f)))
    su = np.sqrt(u)
    t = mesh.triangles[f]
    p = (
        (1 - su)[:, None] * t[:, 0]
        + (su * (1 - v))[:, None] * t[:, 1]
        + (su * v)[:, None] * t[:, 2]
    )
    n = mesh.normals[f]
    tangent = np.cross(n, rng.normal(size=(len(f), 3)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    c = np.exp(rng.uniform(np.log(cos_min), 0.0, len(f))) * np.where(np.arange(len(f)) % 2, 1, -1)
    w = c[:, None] * n + np.sqrt(1 - c**2)[:, None] * tangent
    return f, p, n, w


@pytest.mark.parametrize(
    "mesh",
    [sphere(3), crinkled_sheet(24, 24, amplitude=0.2), sawtooth_sheet(8), pipe_fitting()],
    ids=["sphere", "crinkled", "sawtooth", "pipe_fitting"],
)
def test_normal_offset_rays_never_rehit_their_own_face(mesh):
    """The policy's one guarantee without skipping by id: from every face, into either
    hemisphere and however grazing (|n·w| down to 1e-6), a ray launched
    :func:`normal_offset` off the face never hits that face."""
    f, p, n, w = _face_rays(mesh, np.random.default_rng(0), per_face=8)
    with RayScene(mesh) as scene:
        face, _ = scene.intersect(offset_origins(p, n, w, normal_offset(mesh)), w)
    assert (face >= 0).any()  # the stress meshes do hit themselves elsewhere
    assert not (face == f).any()


def _two_squares(gap: float):
    """Two parallel squares of half-size 0.35 (radius < 0.5, as normalised) ``gap`` apart."""
    h = 0.35
    sq = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    v = np.concatenate([sq, sq + np.array([0.0, 0.0, gap])])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    return from_arrays(v, f, name="gap", normalise=False)


def test_a_face_at_twice_the_offsets_is_hit():
    """A surface at twice either launch offset is found: along the normal (from points on
    the lower square, any upward direction) and along the ray (skipping the own face)."""
    rng = np.random.default_rng(1)
    base = _two_squares(0.0)
    delta, launch = normal_offset(base), launch_distance(base)
    assert delta == 4 * ray_epsilon(base) and launch > 2 * delta
    for gap, along in [(2 * delta, False), (2 * launch, True)]:
        mesh = _two_squares(gap)
        assert normal_offset(mesh) == delta and launch_distance(mesh) == launch
        n_rays = 2000
        p = np.column_stack([rng.uniform(-0.3, 0.3, (n_rays, 2)), np.zeros(n_rays)])
        c = np.exp(rng.uniform(np.log(1e-2), 0.0, n_rays))  # tan θ ≤ 100: stays on the square
        phi = rng.uniform(0, 2 * np.pi, n_rays)
        s = np.sqrt(1 - c**2)
        w = np.column_stack([s * np.cos(phi), s * np.sin(phi), c])
        n = np.tile([0.0, 0.0, 1.0], (n_rays, 1))
        o = p + launch * w if along else offset_origins(p, n, w, delta)
        with RayScene(mesh) as scene:
            face, _ = scene.intersect(o, w)
        assert np.isin(face, [2, 3]).all(), (gap, along)


def test_direct_embree_calls_agree_with_embreex_run():
    """Two bindings of the same library: the direct rtcIntersect1 loop and embreex's own
    ``EmbreeScene.run`` give the same faces and float32 distances, bounded rays included."""
    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    mesh = sphere(4)
    rng = np.random.default_rng(2)
    n = 20_000
    o = rng.uniform(-0.6, 0.6, (n, 3)).astype(np.float32)  # inside and outside the sphere
    d = rng.standard_normal((n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    tfar = rng.choice([np.inf, 0.5, 0.1], n).astype(np.float32)
    reference = EmbreeScene()
    TriangleMesh(reference, np.ascontiguousarray(mesh.triangles, np.float32))
    t_ref = tfar.copy()
    face_ref = reference.run(o, d, dists=t_ref, output=1)["primID"]
    with RayScene(mesh, threads=2) as scene:
        t = tfar.copy()
        face, _ = scene.cast32(o, d, t)
    hit = face_ref >= 0
    assert 0.2 < hit.mean() < 0.9  # both hits and misses (bounded or escaping) are exercised
    np.testing.assert_array_equal(face, face_ref)
    np.testing.assert_array_equal(t, t_ref)


def test_missing_embree_library_is_a_one_line_error(tmp_path, monkeypatch):
    import embreex

    from harness import embree
    from harness.errors import HarnessError

    (tmp_path / "embreex").mkdir()
    monkeypatch.setattr(embreex, "__file__", str(tmp_path / "embreex" / "__init__.py"))
    with pytest.raises(HarnessError, match=r"no Embree 4 library in .*embreex\.libs"):
        embree._library.__wrapped__()
