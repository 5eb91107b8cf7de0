"""Reference radiosity: furnaces, analytic form factors, energy balance, reciprocity,
one-sidedness, determinism; the comparison norms; outputs and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import trimesh

from harness.cli import main
from harness.mesh import from_arrays
from harness.procedural import sphere
from harness.radiosity.compare import LUMA, as_table, breakdown, compare
from harness.radiosity.output import faces_frame, render, tone_map, write_outputs
from harness.radiosity.reference import (
    BACK,
    ESCAPED,
    energy_balance,
    group_form_factors,
    hit_fractions,
    reference_solve,
    trace_scene,
)
from harness.radiosity.scene import SceneObject, ceiling_light, load_scene, make_scene, room

Z = 3.29  # two-sided z-test at the 0.1% level; binomial σ is conservative under stratification


def square(corner, u, v, n=1, name="sq"):
    """A parallelogram corner + s·u + t·v split into n × n quads; front side u × v."""
    s, t = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1), indexing="ij")
    verts = np.asarray(corner) + s.reshape(-1, 1) * u + t.reshape(-1, 1) * np.asarray(v)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    faces = np.concatenate(
        [np.stack([a, a + n + 1, a + n + 2], 1), np.stack([a, a + n + 2, a + 1], 1)]
    )
    return from_arrays(verts, faces, name=name, normalise=False)


def obj(name, mesh, rho=0.0, e=0.0):
    return SceneObject(name, mesh, np.full(3, float(rho)), np.full(3, float(e)))


def f_parallel(x, y):
    """Howell C-11: identical, parallel, directly opposed rectangles a × b at distance c (X=a/c)."""
    a, b = np.sqrt(1 + x * x), np.sqrt(1 + y * y)
    return (2 / (np.pi * x * y)) * (
        np.log(np.sqrt((1 + x * x) * (1 + y * y) / (1 + x * x + y * y)))
        + x * b * np.arctan(x / b)
        + y * a * np.arctan(y / a)
        - x * np.arctan(x)
        - y * np.arctan(y)
    )


def f_perpendicular(h, w):
    """Howell C-14: from a rectangle (w × l) to one (h × l) sharing the edge l, H=h/l, W=w/l."""
    r2 = h * h + w * w
    log_term = (
        ((1 + w * w) * (1 + h * h) / (1 + r2))
        * (w * w * (1 + r2) / ((1 + w * w) * r2)) ** (w * w)
        * (h * h * (1 + r2) / ((1 + h * h) * r2)) ** (h * h)
    )
    return (
        w * np.arctan(1 / w)
        + h * np.arctan(1 / h)
        - np.sqrt(r2) * np.arctan(1 / np.sqrt(r2))
        + 0.25 * np.log(log_term)
    ) / (np.pi * w)


def test_howell_closed_forms_match_the_catalogue():
    np.testing.assert_allclose(f_parallel(1.0, 1.0), 0.1998, atol=5e-5)
    np.testing.assert_allclose(f_perpendicular(1.0, 1.0), 0.2000, atol=5e-5)


PARALLEL = [
    obj("a", square([0, 0, 0], [1, 0, 0], [0, 1, 0]), e=1.0),
    obj("b", square([0, 0, 1], [0, 1, 0], [1, 0, 0]), rho=0.5),
]
PERPENDICULAR = [
    obj("a", square([0, 0, 0], [1, 0, 0], [0, 1, 0]), e=1.0),  # floor, faces +z
    obj("b", square([0, 0, 0], [0, 0, 1], [1, 0, 0]), rho=0.5),  # wall y = 0, faces +y
]


@pytest.mark.parametrize(
    ("objects", "exact"),
    [(PARALLEL, f_parallel(1.0, 1.0)), (PERPENDICULAR, f_perpendicular(1.0, 1.0))],
    ids=["parallel", "perpendicular"],
)
def test_form_factor_estimates_match_closed_forms(objects, exact):
    scene = make_scene(objects)
    n = 8192
    hits, _ = trace_scene(scene, n, seed=1)
    ff = group_form_factors(hits, scene.areas, scene.face_object, 2)
    rays = 2 * n  # two triangles per square
    sigma = np.sqrt(exact * (1 - exact) / rays)
    assert abs(ff[0, 1] - exact) < Z * sigma, (ff[0, 1], exact, sigma)
    assert abs(ff[1, 0] - exact) < Z * sigma  # the same by symmetry (equal areas)
    np.testing.assert_allclose(ff[0].sum(), 1.0)  # every ray is counted once
    assert ff[0, 0] == 0 and ff[0, 3] == 0  # planar squares: no self hits, no back hits


def test_reciprocity_on_unequal_patches():
    """A_i F_ij = A_j F_ji for a unit square and a tilted 0.5 × 2 strip (within MC error)."""
    strip = square([-0.5, 0.25, 1.2], [0.0, 0.5, -0.3], [2.0, 0.0, 0.0], n=2)
    scene = make_scene([obj("a", square([0, 0, 0], [1, 0, 0], [0, 1, 0], n=2), e=1.0),
                        obj("b", strip, rho=0.5)])  # fmt: skip
    n = 4096
    hits, _ = trace_scene(scene, n, seed=2)
    ff = group_form_factors(hits, scene.areas, scene.face_object, 2)
    A = np.bincount(scene.face_object, weights=scene.areas)
    rays = np.bincount(scene.face_object) * n
    s = [np.sqrt(ff[0, 1] * (1 - ff[0, 1]) / rays[0]), np.sqrt(ff[1, 0] * (1 - ff[1, 0]) / rays[1])]
    diff = A[0] * ff[0, 1] - A[1] * ff[1, 0]
    assert ff[0, 1] > 0.05 and ff[1, 0] > 0.05
    assert abs(diff) < Z * np.hypot(A[0] * s[0], A[1] * s[1])


@pytest.mark.parametrize("closed", ["sphere", "box"])
def test_furnace_is_exact(closed):
    """Closed, inward-facing, uniform E and ρ: every ray hits a front, so B = E / (1 − ρ)."""
    if closed == "sphere":
        m = sphere(2, radius=1.0, normalise=False)
        m = from_arrays(m.vertices, m.faces[:, ::-1], normalise=False)  # front inwards
    else:
        m = room((2.0, 1.0, 1.5), subdivisions=3)
    scene = make_scene([SceneObject("f", m, np.array([0.5, 0.3, 0.9]), np.array([1.0, 2.0, 0.5]))])
    r = reference_solve(scene, rays_per_face=8, seed=0, tol=1e-10)
    assert (r.hits >= 0).all()  # exact for any ray count
    np.testing.assert_allclose(r.B, np.tile([2.0, 2.0 / 0.7, 5.0], (m.n_faces, 1)), rtol=1e-8)
    np.testing.assert_allclose(r.noise, 0.0, atol=1e-9)  # every ray gathers the same B
    assert r.converged


def test_energy_balance_closed_and_open():
    light = ceiling_light(size=(0.6, 0.6), height=0.95, center=(0.5, 0.5), subdivisions=1)
    ball = sphere(1, radius=0.2, normalise=False)
    ball = from_arrays(ball.vertices + np.array([0.4, 0.6, 0.25]), ball.faces, normalise=False)
    closed = make_scene([
        SceneObject("room", room((1.0, 1.0, 1.0), 3), np.array([0.7, 0.5, 0.3]), np.zeros(3)),
        obj("light", light, e=5.0), obj("ball", ball, rho=0.6)])  # fmt: skip
    r = reference_solve(closed, rays_per_face=512, seed=3)
    bal = energy_balance(closed, r)
    np.testing.assert_array_equal(bal["escaped"], 0.0)  # closed: nothing leaves
    assert (bal["back"] > 0).all()  # the ceiling sees the light's back side
    np.testing.assert_allclose(bal["absorbed"] + bal["back"], bal["emitted"], rtol=0.01)
    scene = make_scene(PARALLEL)
    r = reference_solve(scene, rays_per_face=4096, seed=4)
    bal = energy_balance(scene, r)
    assert (bal["escaped"] > 0.5 * bal["emitted"]).all()
    total = bal["absorbed"] + bal["escaped"] + bal["back"]
    np.testing.assert_allclose(total, bal["emitted"], rtol=0.01)


def test_back_faces_absorb():
    """Square b above the emitter but facing away: the emitter's rays end on its back."""
    scene = make_scene([obj("a", square([0, 0, 0], [1, 0, 0], [0, 1, 0]), e=1.0, rho=0.5),
                        obj("b", square([0, 0, 1], [1, 0, 0], [0, 1, 0]), rho=0.5)])  # fmt: skip
    r = reference_solve(scene, rays_per_face=2048, seed=5)
    np.testing.assert_array_equal(r.B, [[1.0] * 3, [1.0] * 3, [0.0] * 3, [0.0] * 3])
    np.testing.assert_array_equal(r.direct, 0.0)  # a: coplanar emitters; b: a is behind it
    a, b = r.hits[: r.offsets[2]], r.hits[r.offsets[2] :]
    exact = f_parallel(1.0, 1.0)
    assert abs((a == BACK).mean() - exact) < Z * np.sqrt(exact * (1 - exact) / (2 * 2048))
    assert ((a == BACK) | (a == ESCAPED)).all()
    assert (b == ESCAPED).all()


def test_deterministic_with_seed_and_threads():
    scene = make_scene(PERPENDICULAR)
    a = reference_solve(scene, rays_per_face=64, seed=7, threads=1)
    b = reference_solve(scene, rays_per_face=64, seed=7, threads=2)
    c = reference_solve(scene, rays_per_face=64, seed=8)
    np.testing.assert_array_equal(a.hits, b.hits)
    np.testing.assert_array_equal(a.B, b.B)
    assert not np.array_equal(a.hits, c.hits)


def test_noise_estimate_tracks_seed_spread():
    """The per-face noise is of the size of the spread between independent seeds."""
    scene = make_scene(PARALLEL)
    runs = np.stack([reference_solve(scene, 256, seed=s).B for s in range(12)])
    spread = runs.std(axis=0, ddof=1)[2:]  # the receiving square
    noise = reference_solve(scene, 256, seed=99).noise[2:]
    ratio = noise / spread
    assert (ratio > 0.5).all() and (ratio < 4.0).all(), ratio


def f_corner(a, b, h):
    """Howell B-3: element at distance h below a corner of a parallel a × b rectangle."""
    x, y = a / h, b / h
    sx, sy = np.sqrt(1 + x * x), np.sqrt(1 + y * y)
    return (x / sx * np.arctan(y / sx) + y / sy * np.arctan(x / sy)) / (2 * np.pi)


def f_point_rect(px, py, x0, x1, y0, y1, h):
    """Element at (px, py) facing a parallel rectangle [x0, x1] × [y0, y1] at height h."""

    def g(a, b):
        return np.sign(a) * np.sign(b) * f_corner(np.abs(a), np.abs(b), h)

    return g(x1 - px, y1 - py) - g(x0 - px, y1 - py) - g(x1 - px, y0 - py) + g(x0 - px, y0 - py)


def face_average(scene, faces, f, k=64):
    """Area average of f(x, y) over each face by a k × k midpoint rule (area-uniform map)."""
    u, v = np.meshgrid((np.arange(k) + 0.5) / k, (np.arange(k) + 0.5) / k, indexing="ij")
    r, v = np.sqrt(u.ravel()), v.ravel()
    w = np.stack([1 - r, r * (1 - v), r * v], 1)  # (k², 3) barycentric
    p = np.einsum("sk,fkd->fsd", w, scene.triangles[faces])
    return f(p[..., 0], p[..., 1]).mean(axis=1)


LIGHT_SIDE, LIGHT_HEIGHT = 0.4, 1.0


def light_over_plane(occluded):
    """A 0.4 × 0.4 light (E = 3) facing down at height 1 over a 2 × 2 plane (400 faces); with
    ``occluded``, an opaque sheet at height 0.5 over x < 0 hides half the light from x = 0."""
    a, h = LIGHT_SIDE, LIGHT_HEIGHT
    objects = [
        obj("light", square([-a / 2, -a / 2, h], [0, a, 0], [a, 0, 0]), e=3.0),
        obj("plane", square([-1, -1, 0], [2, 0, 0], [0, 2, 0], n=20), rho=0.5),
    ]
    if occluded:
        objects.append(obj("sheet", square([-3, -3, h / 2], [3, 0, 0], [0, 6, 0])))
    return make_scene(objects)


@pytest.mark.parametrize("occluded", [False, True], ids=["open", "half_occluded"])
def test_direct_term_matches_point_to_rectangle_form_factor(occluded):
    """D on the plane = E × the closed-form point-to-rectangle form factor, face-averaged.
    Occluded: from (px, py) the sheet's edge (x = 0, z = h/2) hides the light's x < −px."""
    a, h = LIGHT_SIDE, LIGHT_HEIGHT
    scene = light_over_plane(occluded)
    r = reference_solve(scene, rays_per_face=2, seed=11, light_samples=64)
    lo, hi = scene.object_ranges[1]
    faces = np.arange(lo, hi)
    c = scene.centroids[faces]
    near = faces[(np.abs(c[:, 0]) < 0.35) & (np.abs(c[:, 1]) < 0.35)]
    x0 = (lambda px: np.clip(-px, -a / 2, a / 2)) if occluded else (lambda px: -a / 2)
    exact = 3.0 * face_average(
        scene, near, lambda px, py: f_point_rect(px, py, x0(px), a / 2, -a / 2, a / 2, h)
    )
    D, sigma = r.direct[near, 0], r.noise[near, 0] / 0.5
    np.testing.assert_allclose(r.direct[near], np.repeat(D[:, None], 3, 1))  # grey
    centre = f_point_rect(0.0, 0.0, x0(0.0), a / 2, -a / 2, a / 2, h)
    if not occluded:
        np.testing.assert_allclose(centre, 4 * f_corner(a / 2, a / 2, h))
        assert (np.abs(D - exact) < Z * sigma + 1e-9).all()
        assert (sigma < 0.01 * D).all()  # smooth integrand: stratification is nearly exact
    else:
        np.testing.assert_allclose(centre, 2 * f_corner(a / 2, a / 2, h))  # half by symmetry
        penumbra = sigma > 0
        assert penumbra.sum() > 0.5 * len(near)
        assert abs((D - exact).sum()) < Z * np.sqrt((sigma**2).sum())  # no bias
        assert np.median(np.abs(D - exact)[penumbra] / sigma[penumbra]) < 1.2  # N(0,1): 0.67
        assert (np.abs(D - exact) < 0.1 * exact.max()).all()
    np.testing.assert_allclose(r.B[near], 0.5 * r.direct[near])  # nothing else to gather


def noise_and_spread(scene, seeds=12, **kw):
    runs = [reference_solve(scene, seed=s, **kw) for s in range(seeds)]
    spread = np.stack([r.B for r in runs]).std(axis=0, ddof=1)
    return np.stack([r.noise for r in runs]).mean(axis=0), spread


@pytest.mark.parametrize("case", ["penumbra", "room"])
def test_noise_estimate_tracks_seed_spread_direct_and_indirect(case):
    """Penumbra (direct term only) and a lit room (direct + gathered): the per-face noise is
    of the size of the spread between seeds (median 0.7–2.5×, 90% of faces 0.5–4×)."""
    if case == "penumbra":
        scene = light_over_plane(True)
        noise, spread = noise_and_spread(scene, rays_per_face=2, light_samples=16)
    else:
        scene = small_scene()
        noise, spread = noise_and_spread(scene, rays_per_face=64, light_samples=16)
    keep = spread[:, 0] > 0
    ratio = noise[keep, 0] / spread[keep, 0]
    assert keep.sum() > 40
    assert 0.7 < np.median(ratio) < 2.5, np.quantile(ratio, [0.05, 0.5, 0.95])
    assert np.mean((ratio > 0.5) & (ratio < 4.0)) > 0.9, np.quantile(ratio, [0.05, 0.5, 0.95])


def test_explicit_light_agrees_with_plain_gathering_on_cornell():
    """Independent estimators on the Cornell scene. Direct light: the new D (emitter form
    factors and shadow rays) vs E × the fraction of plain cosine rays hitting the light, per
    face and per object within their noise (binomial σ of the rays at the new D). Full
    radiosity: emitter sampling + gathered reflection vs gathering everything, per object
    within the combined noise inflated by 1/(1 − ρ_max) (the old estimator's per-face errors
    add up coherently through the bounces); with 8x fewer rays the new noise is < 1/3."""
    scene = load_scene(Path(__file__).parents[1] / "configs" / "scenes" / "cornell.toml")
    old = reference_solve(scene, rays_per_face=256, seed=1, light_samples=0, area_boost=1)
    new = reference_solve(scene, rays_per_face=32, seed=2, light_samples=32, area_boost=1)
    k_light = scene.names.index("light")
    n_obj = len(scene.objects)
    frac = hit_fractions(old.hits, scene.face_object, n_obj, old.offsets)[:, k_light]
    E = scene.emission[scene.face_object == k_light][0, 0]
    d_new, s_new = new.direct[:, 0], new.noise[:, 0] / np.maximum(scene.reflectance[:, 0], 1e-12)
    p = np.clip(d_new / E, 0.0, 1.0)  # the hit probability if both agree (score test)
    d_old, s_old = E * frac, E * np.sqrt(p * (1 - p) / np.maximum(old.counts, 1))
    receivers = scene.face_object != k_light
    sigma = np.hypot(s_old, s_new)[receivers]
    z = (d_new - d_old)[receivers] / np.where(sigma > 0, sigma, np.inf)
    assert np.mean(np.abs(z) > Z) < 0.005 and np.sqrt(np.mean(z**2)) < 1.0
    w = scene.areas
    inflate = 1.0 / (1.0 - scene.reflectance.max())
    for k in range(n_obj):
        sel = scene.face_object == k
        ww = w[sel] / w[sel].sum()
        if k != k_light:
            pooled = np.sqrt(ww**2 @ (s_old[sel] ** 2 + s_new[sel] ** 2))
            assert abs(ww @ (d_new[sel] - d_old[sel])) < Z * pooled, scene.names[k]
        pooled_b = inflate * np.sqrt(ww**2 @ (old.noise[sel] ** 2 + new.noise[sel] ** 2))
        assert (np.abs(ww @ (new.B[sel] - old.B[sel])) <= Z * pooled_b + 1e-12).all()
    a = compare(new.B, new.B, w, new.noise)
    b = compare(old.B, old.B, w, old.noise)
    assert a["noise_L1"] < b["noise_L1"] / 3, (a["noise_L1"], b["noise_L1"])  # 8x fewer rays
    balance = energy_balance(scene, new)
    np.testing.assert_allclose(balance["absorbed"] + balance["back"], balance["emitted"], rtol=0.01)


def test_compare_known_norms():
    R = np.ones((4, 3))
    areas = np.array([1.0, 1.0, 2.0, 0.0])
    e = np.zeros((4, 3))
    e[0, 1] = 0.4  # green error on face 0
    e[2] = [0.1, 0.1, 0.1]
    e[3] = 100.0  # zero-area face: ignored
    noise = np.full((4, 3), 0.05)
    out = compare(R + e, R, areas, noise)
    w = np.array([0.25, 0.25, 0.5])
    np.testing.assert_allclose(out["L1_g"], 0.25 * 0.4 + 0.5 * 0.1)
    np.testing.assert_allclose(out["L1_r"], 0.5 * 0.1)
    np.testing.assert_allclose(out["L2_g"], np.sqrt(0.25 * 0.16 + 0.5 * 0.01))
    np.testing.assert_allclose(out["Linf_g"], 0.4)
    ey = np.array([0.4 * LUMA[1], 0.0, 0.1])
    np.testing.assert_allclose(out["L1"], w @ ey)
    np.testing.assert_allclose(out["L2_Y"], np.sqrt(w @ ey**2))
    np.testing.assert_allclose(out["Linf"], 0.4 * LUMA[1])
    np.testing.assert_allclose(out["noise_L2_r"], 0.05)
    np.testing.assert_allclose(out["noise_L1"], 0.05 * LUMA.sum())
    assert out["faces"] == 3
    assert out["below_noise_L1"] is False and out["below_noise_Linf"] is False
    half = compare(2 * (R + e), 2 * R, areas)  # relative norms are scale-invariant
    np.testing.assert_allclose(half["L2_b"], out["L2_b"])
    assert "noise_L1" not in half
    table = as_table(out)
    assert len(table) == 12
    np.testing.assert_allclose(table.query("norm == 'L1' and channel == 'g'")["error"], 0.15)
    same = compare(R, R, areas, noise)
    assert same["L2"] == 0.0 and same["below_noise_L2"]


def test_breakdown_per_object_and_quintile():
    """Each object's norms are relative to its own mean; quintiles split it by brightness."""
    R = np.concatenate([np.full((2, 3), 10.0), np.arange(1.0, 11.0)[:, None] * np.ones(3)])
    areas = np.array([100.0, 100.0, *np.ones(10)])
    objects = np.array(["wall"] * 2 + ["statue"] * 10)
    B = R.copy()
    B[2:] *= 1.5  # statue 50% too bright, walls exact
    B[0] += 1.0  # one wall face 10% too bright
    g = breakdown(B, R, areas, objects, noise=np.full((12, 3), 0.1))
    whole = g.set_index(["scope", "object", "quintile"])
    np.testing.assert_allclose(whole.loc[("object", "statue", 0), "L1"], 0.5)
    np.testing.assert_allclose(whole.loc[("object", "statue", 0), "bias"], 0.5)
    np.testing.assert_allclose(whole.loc[("object", "wall", 0), "L1"], 0.05)
    np.testing.assert_allclose(whole.loc[("object", "wall", 0), "Linf"], 0.1)
    overall = compare(B, R, areas)["L1"]
    np.testing.assert_allclose(whole.loc[("all", "", 0), "L1"], overall)
    assert overall < 0.1  # area weighting hides the statue
    q = g.query("scope == 'quintile' and object == 'statue'")
    assert list(q["quintile"]) == [1, 2, 3, 4, 5] and (q["faces"] == 2).all()
    np.testing.assert_allclose(q["mean_ref"], [1.5, 3.5, 5.5, 7.5, 9.5])
    np.testing.assert_allclose(q["L1"], 0.5)
    np.testing.assert_allclose(whole.loc[("object", "statue", 0), "noise_L1"], 0.1 / 5.5)


def small_scene():
    light = ceiling_light((0.4, 0.4), 0.95, (0.5, 0.5), 1)
    walls = SceneObject("room", room((1.0, 1.0, 1.0), 2), np.full(3, 0.5), np.zeros(3))
    return make_scene([walls, obj("light", light, e=4.0)])


def test_outputs(tmp_path):
    scene = small_scene()
    r = reference_solve(scene, 32, seed=0)
    paths = write_outputs(tmp_path, scene, r.B, r.noise, image=False)
    assert {p.name for p in paths} == {"faces.csv", "room.ply", "light.ply"}
    faces = pd.read_csv(tmp_path / "faces.csv")
    assert list(faces["object"]) == ["room"] * 48 + ["light"] * 2
    np.testing.assert_array_equal(faces["face"], [*range(48), 0, 1])
    np.testing.assert_allclose(faces[["B_r", "B_g", "B_b"]], r.B)
    np.testing.assert_allclose(faces[["noise_r", "noise_g", "noise_b"]], r.noise)
    ply = trimesh.load(tmp_path / "room.ply", process=False)
    colours = tone_map(scene, r.B)
    np.testing.assert_array_equal(ply.visual.face_colors[:, :3], colours[:48])
    np.testing.assert_allclose(ply.vertices, scene.objects[0].mesh.vertices, atol=1e-6)
    order = np.argsort(r.B[:48, 0])
    assert (np.diff(colours[:48, 0][order].astype(int)) >= 0).all()  # tone map is monotone
    np.testing.assert_array_equal(colours[48:], 255)  # emitters saturate
    img = render(scene, colours, width=32, height=24)
    seen = {tuple(c) for c in img.reshape(-1, 3)}
    assert seen <= {tuple(c) for c in colours} | {(40, 40, 40), (0, 0, 0)}
    assert len(seen) > 3
    assert list(faces_frame(scene, r.B).columns) == ["object", "face", "area", "B_r", "B_g", "B_b"]


def test_cli_reference_and_compare(tmp_path, capsys):
    scene_file = tmp_path / "s.toml"
    scene_file.write_text(
        '[[object]]\nname = "room"\nmesh = "procedural:room"\nreflectance = 0.5\nemission = 0.0\n'
        "[object.params]\nsize = [1.0, 1.0, 1.0]\nsubdivisions = 2\n"
        '[[object]]\nname = "light"\nmesh = "procedural:ceiling_light"\nreflectance = 0.0\n'
        "emission = 4.0\n[object.params]\nsize = [0.4, 0.4]\nheight = 0.95\n"
        "center = [0.5, 0.5]\nsubdivisions = 1\n"
    )
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["reference", str(scene_file), "--rays", "16", "--out", str(a), "--no-image"]) == 0
    assert main(["reference", str(scene_file), "--rays", "16", "--seed", "1", "--out", str(b),
                 "--no-image"]) == 0  # fmt: skip
    summary = pd.read_csv(a / "reference.csv")
    assert summary["rays_per_face"][0] == 16 and bool(summary["converged"][0])
    assert summary["light_samples"][0] == 64 and summary["area_boost"][0] == 16
    assert main(["compare", str(a), str(a), "--out", str(tmp_path / "self.csv")]) == 0
    assert json.loads((tmp_path / "self.json").read_text())["L1"] == 0.0
    assert main(["compare", str(b), str(a)]) == 0
    res = json.loads((b / "compare.json").read_text())
    assert 0 < res["L1"] < res["Linf"]
    groups = pd.read_csv(b / "compare_objects.csv")
    assert set(groups["scope"]) == {"all", "object", "quintile"}
    np.testing.assert_allclose(groups.query("scope == 'all'")["L1"], res["L1"])
    frame = pd.read_csv(a / "faces.csv")
    frame.iloc[:-1].to_csv(tmp_path / "short.csv", index=False)
    (tmp_path / "short").mkdir()
    (tmp_path / "short.csv").rename(tmp_path / "short" / "faces.csv")
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "short"), str(a)]) == 2
    assert "faces.csv have 49 and 50 rows" in capsys.readouterr().err
    frame.loc[3, "face"] = 99
    (tmp_path / "swapped").mkdir()
    frame.to_csv(tmp_path / "swapped" / "faces.csv", index=False)
    assert main(["compare", str(tmp_path / "swapped"), str(a)]) == 2
    assert "differ at row 3 (room face 99 vs room face 3)" in capsys.readouterr().err
    assert main(["reference", str(tmp_path / "none.toml")]) == 2
    capsys.readouterr()
    assert main(["reference", str(scene_file), "--light-samples", "1"]) == 2
    assert "--light-samples: need 0 or at least 2, got 1" in capsys.readouterr().err


def test_coincident_faces_one_rule():
    """Coincident faces (below float32 resolution): the later object covers the earlier one
    (it takes the direct light, the earlier gets none), and a ray reaching a sheet's back
    where its twin's front lies is a front hit on the twin, not a back hit."""
    light = square([0.3, 0.3, 1.0], [0.0, 0.4, 0.0], [0.4, 0.0, 0.0], name="light")
    low = square([0.0, 0.0, 1e-9], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], n=2, name="low")
    top = square([0.0, 0.0, 1e-9], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], n=2, name="top")
    scene = make_scene([obj("light", light, e=1.0), obj("low", low), obj("top", top)])
    r = reference_solve(scene, rays_per_face=16, seed=0)
    (l0, l1), (t0, t1) = scene.object_ranges[1], scene.object_ranges[2]
    assert (r.direct[l0:l1] == 0).all()
    alone = reference_solve(
        make_scene([obj("light", light, e=1.0), obj("top", top)]), rays_per_face=16, seed=0
    )
    flux = (scene.areas[t0:t1] * r.direct[t0:t1, 0]).sum()
    np.testing.assert_allclose(flux, (scene.areas[t0:t1] * alone.direct[2:, 0]).sum(), rtol=0.02)
    # A sheet: the top square's back twin faces down; the light's rays reach the twin's
    # back, which resolves to the top square's front instead of a back hit.
    back = square([0.0, 0.0, 1e-9], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], n=2, name="back")
    sheet = make_scene([obj("light", light, e=1.0), obj("back", back), obj("top", top)])
    hits, _ = trace_scene(sheet, 64, seed=1)
    lo, hi = sheet.object_ranges[0]
    on = hits[lo:hi]
    assert not (on == BACK).any()
    assert np.isin(on[on >= 0], np.arange(*sheet.object_ranges[2])).mean() > 0.3


def test_no_face_below_minus_three_noise():
    """Issue 16: reference radiosity is never negative beyond its stated noise. Under the
    half-occluding sheet the direct term's control variate overshoots below 0 (without the
    clip at 0, 4 light samples per face leave 24–39 of the 804 faces below −3σ at seeds
    0–2); with it ``D >= 0`` and ``B >= E`` on every face."""
    scene = light_over_plane(True)
    for seed in range(3):
        r = reference_solve(scene, rays_per_face=4, light_samples=4, seed=seed)
        assert (r.direct >= 0).all()
        assert (r.B >= -3 * r.noise).all()
        assert (r.B >= scene.emission).all()
