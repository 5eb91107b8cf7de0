"""Visible projected area: shared rays against the naive per-cluster oracle, analytic values,
bounds, determinism, invariance, and the traps met on the real models."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from cluster_trees import median_split_tree, scan_crop
from conftest import real_model_path

from harness.attributes import compute_attributes
from harness.directions import sphere_directions
from harness.errors import HarnessError
from harness.estimators import nupa, supa
from harness.hierarchy import build_hierarchy
from harness.mesh import from_arrays, load_mesh
from harness.procedural import (
    crinkled_sheet,
    disc,
    extrude_profile,
    hemisphere,
    sawtooth_sheet,
    sphere,
    teacup,
)
from harness.tree import from_merges
from harness.vpa import sample_points, vpa, vpa_blocks
from harness.vpa.naive import naive_ray_count, vpa_naive
from harness.vpa.tree_queries import lca_and_child

DIRS16 = sphere_directions(16)


def _xz(theta_deg: float) -> np.ndarray:
    """Unit direction in the x–z plane at angle theta from +z towards +x (y exactly 0)."""
    t = np.radians(theta_deg)
    return np.array([[np.sin(t), 0.0, np.cos(t)]])


def _shared(mesh, tree, dirs, **kw):
    parts = list(vpa_blocks(mesh, tree, dirs, **kw, with_counts=True))
    v = np.concatenate([p[1] for p in parts], axis=1)
    n = np.concatenate([p[2] for p in parts], axis=1)
    return v, n, sum(p[3] for p in parts)


def assert_matches_naive(mesh, tree, dirs, **kw):
    """Same visibility decisions as the per-cluster walks, sample by sample."""
    v, n, rays = _shared(mesh, tree, dirs, **kw)
    vn, nn, _ = vpa_naive(mesh, tree, dirs, **kw)
    # Integer visible-sample counts agree exactly: one differing decision changes one count.
    np.testing.assert_array_equal(n, nn)
    # The sums differ only by summation order (+w/-w telescoping against direct sums).
    np.testing.assert_allclose(v, vn, rtol=1e-12, atol=1e-14 * mesh.areas.sum())
    np.testing.assert_array_equal(v[n == 0], 0.0)
    np.testing.assert_array_equal(vn[nn == 0], 0.0)
    return v, n, rays


PROCEDURAL = {
    "teacup": lambda: teacup(),
    "sawtooth": lambda: sawtooth_sheet(teeth=4, segments=3),
    "crinkled": lambda: crinkled_sheet(16, 16, amplitude=0.1),
    "hemisphere": lambda: hemisphere(8, 24),
}


@pytest.mark.parametrize("name", sorted(PROCEDURAL))
@pytest.mark.parametrize("estimator,k", [("centroid", 1), ("stratified", 4)])
def test_shared_rays_equal_naive_per_cluster(name, estimator, k):
    mesh = PROCEDURAL[name]()
    tree = build_hierarchy(mesh)
    _v, n, rays = assert_matches_naive(mesh, tree, DIRS16, estimator=estimator, samples=k)
    occluded = (n[tree.root] < n[: mesh.n_faces].sum(axis=0)).any()
    assert occluded == (name != "hemisphere")  # seen from outside, a convex cap hides nothing
    assert rays < naive_ray_count(mesh, tree, DIRS16, k)


def test_shared_rays_equal_naive_on_median_split_tree():
    mesh = teacup()
    assert_matches_naive(mesh, median_split_tree(mesh), DIRS16)


@pytest.mark.real
def test_shared_rays_equal_naive_on_real_teacup():
    mesh = load_mesh(real_model_path("teacup_newell_1040"))
    assert_matches_naive(mesh, build_hierarchy(mesh), sphere_directions(9))


@pytest.mark.real
def test_shared_rays_equal_naive_on_a_crop_of_a_scan():
    mesh = scan_crop(real_model_path("stanford_bunny_69k"))
    assert 1500 < mesh.n_faces < 5000
    tree = build_hierarchy(mesh)
    _, n, _ = assert_matches_naive(
        mesh, tree, sphere_directions(4), estimator="stratified", samples=2
    )
    assert (n[tree.root] < n[: mesh.n_faces].sum(axis=0)).any()  # some occlusion happens


# ------------------------------------------------------------------- analytic values


def test_flat_disc_vpa_equals_supa_equals_area_cosine():
    mesh = disc(4, 24, normalise=False)
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(484)
    v = vpa(mesh, tree, dirs, block=128)
    at = compute_attributes(mesh, tree)
    cos = np.clip(dirs[:, 2], 0, None)
    np.testing.assert_allclose(v, at.A[:, None] * cos, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v, supa(at, dirs), rtol=1e-12, atol=1e-15)


def test_closed_sphere_root_vpa_tends_to_pi_r_squared():
    """Centroid estimator on icospheres of radius 1: all front faces see out (convex), so the
    root's VPA is the polyhedron's projected area, below πr² by O(h²): 4x fewer per level."""
    dirs = sphere_directions(16)
    errors = []
    for sub in (2, 3, 4):
        mesh = sphere(sub, normalise=False)
        v = vpa(mesh, median_split_tree(mesh), dirs)
        errors.append(np.abs(v[-1] / np.pi - 1.0).max())
    assert errors[-1] < 2e-3
    assert errors[0] / errors[1] > 3.0 and errors[1] / errors[2] > 3.0


SAW = dict(teeth=4, pitch=1.0, height=0.5, width=2.0)


def _sawtooth_exact(theta_deg: float) -> tuple[float, float]:
    """Root (VPA, SUPA) of the plain sawtooth sheet in direction theta (x–z plane), closed form.

    The profile runs over T teeth of pitch p and height h from (0, 0) to (L, 0), L = T·p;
    ω = (sin θ, 0, cos θ). Seen along ω the front-most surface is a front-facing (falling or
    rising) slope wherever the sheet is seen at all, so the visible length is the width of the
    profile's projection onto s = x cos θ − z sin θ, and SUPA is W · (s(end) − s(start))⁺.
    The path lies between the end-point lines (VPA = SUPA) iff every peak has s between
    s(start) and s(end): h |tan θ| <= p / 2 (here |θ| <= 45°). Beyond that the first (or last)
    peak sticks out and VPA − SUPA = W (h |sin θ| − (p/2) cos θ).
    """
    T, p, h, W = SAW["teeth"], SAW["pitch"], SAW["height"], SAW["width"]
    t = np.radians(theta_deg)
    xs = np.arange(2 * T + 1) * p / 2
    zs = h * (np.arange(2 * T + 1) % 2)
    proj = xs * np.cos(t) - zs * np.sin(t)
    return W * (proj.max() - proj.min()), W * max(proj[-1] - proj[0], 0.0)


@pytest.mark.parametrize("theta", [0.0, 20.0, -30.0, 45.0, -45.0])
def test_sawtooth_vpa_equals_supa_inside_end_point_lines(theta):
    mesh = sawtooth_sheet(**SAW, segments=3, normalise=False)
    tree = build_hierarchy(mesh)
    w = _xz(theta)
    exact_vpa, exact_supa = _sawtooth_exact(theta)
    np.testing.assert_allclose(exact_vpa, exact_supa, rtol=1e-12)
    at = compute_attributes(mesh, tree)
    for est, k in [("centroid", 1), ("stratified", 4)]:
        v = vpa(mesh, tree, w, estimator=est, samples=k)
        np.testing.assert_allclose(v[tree.root, 0], exact_vpa, rtol=1e-9)
        np.testing.assert_allclose(v[tree.root], supa(at, w)[tree.root], rtol=1e-9)


def test_sawtooth_side_on_vpa_exceeds_supa_and_the_half_tooth_end_case():
    """Plain sheet side-on (θ = ±90°): the end-point lines coincide (Fig. 47c), SUPA = 0 but one
    end slope is fully visible, VPA = h·W. With the half tooth (Fig. 41) the end points differ
    in height: exactly side-on the whole path lies between the end-point lines, so
    VPA = SUPA (h·W from −x; 0 from +x, where the back of the end wall hides everything);
    a little above side-on from +x (θ = 80°) the first peak sticks out and VPA > SUPA."""
    h, W = SAW["height"], SAW["width"]
    for half, expect in [(False, {90.0: (h * W, 0.0), -90.0: (h * W, 0.0)}),
                         (True, {90.0: (0.0, 0.0), -90.0: (h * W, h * W)})]:  # fmt: skip
        mesh = sawtooth_sheet(**SAW, segments=3, half_tooth_end=half, normalise=False)
        tree = build_hierarchy(mesh)
        at = compute_attributes(mesh, tree)
        for theta, (e_vpa, e_supa) in expect.items():
            w = _xz(theta)
            if not half:
                np.testing.assert_allclose(_sawtooth_exact(theta), (e_vpa, e_supa), atol=1e-12)
            v = vpa(mesh, tree, w, estimator="stratified", samples=4)[tree.root, 0]
            np.testing.assert_allclose(v, e_vpa, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(supa(at, w)[tree.root, 0], e_supa, atol=1e-12)
        if half:
            w = _xz(80.0)
            v = vpa(mesh, tree, w, estimator="stratified", samples=16)[tree.root, 0]
            assert v > supa(at, w)[tree.root, 0] + 0.5


def test_stratified_vpa_converges_on_a_partly_shadowed_sawtooth(capsys):
    """θ = 62°: each falling slope but the last is partly shadowed by the next tooth; the root
    VPA is W·((L − p/2) cos θ + h sin θ). Report error against K (shown with pytest -s)."""
    theta = 62.0
    mesh = sawtooth_sheet(**SAW, segments=2, normalise=False)
    tree = build_hierarchy(mesh)
    w = _xz(theta)
    exact, supa_val = _sawtooth_exact(theta)
    assert exact > supa_val
    rows = []
    for est, k in [("centroid", 1), ("stratified", 1), ("stratified", 4), ("stratified", 16),
                   ("stratified", 64), ("stratified", 256)]:  # fmt: skip
        v = vpa(mesh, tree, w, estimator=est, samples=k)[tree.root, 0]
        rows.append((est, k, abs(v - exact) / exact))
    with capsys.disabled():
        print("\nsawtooth 62 deg: estimator, K, relative error of root VPA")
        for r in rows:
            print(f"  {r[0]:10s} {r[1]:4d} {r[2]:.2e}")
    strat = [e for est, _, e in rows if est == "stratified"]
    assert strat[-1] < 2e-3
    assert strat[-1] < strat[0] / 10
    assert strat[-1] < rows[0][2]  # better than the thesis's centroid estimator


# ------------------------------------------------------------------- bounds and exactness


def test_vpa_between_zero_and_nupa_and_exact_zero_when_nothing_visible():
    mesh = teacup()
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(64)
    at = compute_attributes(mesh, tree)
    for est, k in [("centroid", 1), ("stratified", 3)]:
        v, n, _ = _shared(mesh, tree, dirs, estimator=est, samples=k)
        assert (v >= 0).all()
        assert (v <= nupa(at, dirs) * (1 + 1e-12) + 1e-15).all()
        np.testing.assert_array_equal(v[n == 0], 0.0)
        assert (v[n > 0] > 0).all()
        assert (n == 0).any() and (n[tree.root] < n[: mesh.n_faces].sum(axis=0)).any()
        # leaves are never occluded by themselves
        np.testing.assert_allclose(v[: mesh.n_faces], nupa(at, dirs)[: mesh.n_faces], rtol=1e-12)
        if est == "centroid":
            # bit for bit: a single face can never be a (SUPA - VPA > 0) exception
            np.testing.assert_array_equal(v[: mesh.n_faces], supa(at, dirs)[: mesh.n_faces])


def test_lca_depths_and_children_match_a_walk_to_the_root():
    mesh = teacup()
    tree = build_hierarchy(mesh)
    rng = np.random.default_rng(0)
    f, g = rng.integers(0, mesh.n_faces, (2, 500))
    g = np.where(f == g, (g + 1) % mesh.n_faces, g)

    def chain(x):
        out = []
        while x >= 0:
            out.append(x)
            x = tree.parent[x]
        return out

    lca = [next(c for c in chain(a) if c in set(chain(b))) for a, b in zip(f, g, strict=True)]
    child = [chain(a)[chain(a).index(c) - 1] for a, c in zip(f, lca, strict=True)]
    depth, got = lca_and_child(tree, f, g)
    np.testing.assert_array_equal(depth, tree.depth[lca])
    np.testing.assert_array_equal(got, child)


def test_narrow_lca_table_gives_the_same_lcas():
    """The walk's uint32 sparse table (depth and split packed in 32 bits) answers every query
    as the int64 one; a tree too deep to pack keeps int64."""
    from cluster_trees import chain_tree

    from harness.vpa.tree_queries import _lca_many, lca_table, table_shift

    rng = np.random.default_rng(1)
    for tree in (build_hierarchy(teacup()), chain_tree(3000)):
        args = (tree.left, tree.right, tree.end, tree.depth, tree.n_faces)
        wide, narrow = lca_table(*args), lca_table(*args, True)
        assert wide[0].dtype == np.int64 and table_shift(wide[0]) == 32
        assert narrow[0].dtype == np.uint32 and narrow[0].nbytes * 2 == wide[0].nbytes
        i, j = rng.integers(0, tree.n_faces, (2, 2000))
        j = np.where(i == j, (j + 1) % tree.n_faces, j)
        for a, b in ((i, j), (j, i)):
            got = _lca_many(narrow[0], narrow[1], a, b, table_shift(narrow[0]))
            want = _lca_many(wide[0], wide[1], a, b, 32)
            for x, y in zip(got, want, strict=True):
                np.testing.assert_array_equal(x, y)
    deep = chain_tree(70_000)  # depth 69,998 and 17 bits of split: no room in 32 bits
    st = lca_table(deep.left, deep.right, deep.end, deep.depth, deep.n_faces, True)[0]
    assert st.dtype == np.int64 and table_shift(st) == 32


def test_stratified_points_lie_on_their_faces_and_cover_them_evenly():
    mesh = disc(2, 8, normalise=False)
    pts = sample_points(mesh, "stratified", 16, seed=3)
    t = mesh.triangles
    # barycentric coordinates of each sample in its own triangle
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    rel = pts - t[:, None, 0]
    m = np.stack([e1, e2], axis=2)[:, None]  # (F, 1, 3, 2)
    bc = np.linalg.lstsq(m[0, 0], rel[0].T, rcond=None)[0].T
    assert (bc >= -1e-12).all() and (bc.sum(axis=1) <= 1 + 1e-12).all()
    np.testing.assert_allclose(
        pts.mean(axis=1), mesh.centroids, atol=0.15 * np.sqrt(mesh.areas.max())
    )
    np.testing.assert_array_equal(pts, sample_points(mesh, "stratified", 16, seed=3))
    assert not np.array_equal(pts, sample_points(mesh, "stratified", 16, seed=4))


# ------------------------------------------------------------------- determinism, invariance


def test_runs_and_thread_counts_give_identical_results():
    mesh = teacup()
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(36)
    a = _shared(mesh, tree, dirs, estimator="stratified", samples=4, threads=2, block=7)
    b = _shared(mesh, tree, dirs, estimator="stratified", samples=4, threads=2, block=7)
    c = _shared(mesh, tree, dirs, estimator="stratified", samples=4, threads=1, block=36)
    for x, y in [(a, b), (a, c)]:
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[1], y[1])
        assert x[2] == y[2]


def test_counts_are_optional_and_do_not_change_the_vpa():
    mesh = teacup()
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(36)
    without = list(vpa_blocks(mesh, tree, dirs, block=10))
    with_counts = list(vpa_blocks(mesh, tree, dirs, block=10, with_counts=True))
    assert all(n is None for _, _, n, _ in without)
    for (_, v, _, r), (_, w, n, s) in zip(without, with_counts, strict=True):
        np.testing.assert_array_equal(v, w)
        assert r == s
        # VPA is exactly 0 where no sample is visible, and positive where one is
        assert ((w == 0) == (n == 0)).all() and (n >= 0).all()


def test_pre_order_rows_and_ray_chunks_do_not_change_the_vpa(monkeypatch):
    """The engine's own rows (the internal nodes in pre-order; the leaves by formula) are the
    (C, d) results reordered, for every estimator (exact: every node's rows); rays traced in
    chunks of a few directions give the same bits."""
    import harness.vpa.engine as engine
    from harness.vpa import pre_order_nodes
    from harness.vpa.leaves import leaf_vpa

    mesh = teacup()
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(36)
    order = pre_order_nodes(tree)
    inner = order[order >= tree.n_faces]
    for kw in ({}, {"estimator": "stratified", "samples": 4}, {"estimator": "exact"}):
        ref = _shared(mesh, tree, dirs, **kw, block=10)
        rows = list(vpa_blocks(mesh, tree, dirs, **kw, block=10, with_counts=True, pre_order=True))
        v = np.concatenate([r[1].rows for r in rows])
        n = np.concatenate([r[2] for r in rows])
        nodes = order if kw.get("estimator") == "exact" else inner
        np.testing.assert_array_equal(v, ref[0][nodes].T)
        np.testing.assert_array_equal(n, ref[1][nodes].T)
        assert sum(r[3] for r in rows) == ref[2]
        if kw.get("estimator") != "exact":
            w = np.concatenate([r[1].dirs for r in rows])
            k = rows[0][1].samples
            leaves = [
                [leaf_vpa(mesh.area_normals, f, x, k) for x in w] for f in range(tree.n_faces)
            ]
            np.testing.assert_array_equal(
                [[a for a, _ in r] for r in leaves], ref[0][: tree.n_faces]
            )
            np.testing.assert_array_equal(
                [[b for _, b in r] for r in leaves], ref[1][: tree.n_faces]
            )
    ref = _shared(mesh, tree, dirs, estimator="stratified", samples=4, block=10)
    fronts = (mesh.area_normals @ dirs.T > 0).sum(axis=0)
    monkeypatch.setattr(engine, "MAX_RAYS", 3 * 4 * int(fronts.max()))  # ~3 directions a chunk
    assert len(engine._chunks(np.concatenate([[0], np.cumsum(fronts[:10])]), 4)) >= 3
    chunked = _shared(mesh, tree, dirs, estimator="stratified", samples=4, block=10)
    for x, y in zip(ref, chunked, strict=True):
        np.testing.assert_array_equal(x, y)
    monkeypatch.setattr(engine, "TILE_FACES", 1)  # a work item per face
    tiled = _shared(mesh, tree, dirs, estimator="stratified", samples=4, block=10)
    for x, y in zip(ref, tiled, strict=True):
        np.testing.assert_array_equal(x, y)


def test_tile_items_cover_every_ray_once_in_tiles_of_faces():
    """The walk's work items: each ray of the chunk in exactly one item, each item's rays
    from one tile of consecutive DFS positions, tiles in order, at most TILE_FACES faces."""
    import harness.vpa.engine as engine

    rng = np.random.default_rng(3)
    n_faces, k = 10_000, 4
    front = rng.random((5, n_faces)) < 0.5
    starts = np.concatenate([[0], np.cumsum(front.sum(axis=1))])
    pp = np.concatenate([np.flatnonzero(f) for f in front]).astype(np.int32)
    items = engine.tile_items(starts, pp, k, 1, 4, n_faces, threads=2)
    assert len(items) >= max(32, n_faces // engine.TILE_FACES)
    rays = np.concatenate([np.arange(a, b) for (segs,) in items for a, b in segs])
    np.testing.assert_array_equal(np.sort(rays), np.arange(starts[1] * k, starts[4] * k))
    last = -1
    for (segs,) in items:
        pos = pp[np.concatenate([np.arange(a, b) for a, b in segs]) // k]
        assert pos.min() > last and pos.max() - pos.min() < engine.TILE_FACES
        last = pos.max()


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize(
    "transform",
    ["scale 1e-4", "scale 1e4", "translate 1e5", "rotate"],
)
def test_vpa_over_area_is_invariant_under_similarity_of_the_input(transform):
    """Mesh normalises its input, so VPA/A moves only by rounding: |Δ(VPA/A)| <= 1e-8 (the
    translation by 1e5 costs ~1e-11 of the normalised coordinates; grazing samples, whose
    weight is tiny, may flip). Stratified jitter and generic directions keep rays off edges."""
    base = teacup(normalise=False)
    rng = np.random.default_rng(5)
    dirs = rng.standard_normal((12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    v, f = base.vertices, base.faces
    dirs2 = dirs
    if transform.startswith("scale"):
        v2 = v * float(transform.split()[1])
    elif transform.startswith("translate"):
        v2 = v + 1e5
    else:
        rot = _rotation(2)
        v2, dirs2 = v @ rot.T, dirs @ rot.T
    m1 = from_arrays(v, f)
    m2 = from_arrays(v2, f)
    tree = build_hierarchy(m1)
    a1 = compute_attributes(m1, tree).A[:, None]
    a2 = compute_attributes(m2, tree).A[:, None]
    r1 = vpa(m1, tree, dirs, estimator="stratified", samples=4) / a1
    r2 = vpa(m2, tree, dirs2, estimator="stratified", samples=4) / a2
    np.testing.assert_allclose(r2, r1, rtol=0, atol=1e-8)


# ------------------------------------------------------------------- traps and input checks


def test_grazing_directions_on_a_cad_like_flat_model_terminate():
    """Trap: cos(π/2) ≈ 6e-17 made faces in planes x = const front-facing; their rays slid along
    the plane and the multi-hit loop practically never ended. Snapped directions give the
    axis-aligned result, and each sample is one traversal (its filter sees each candidate
    hit once), so no ray can slide along a plane at all."""
    # an L-shaped extruded bracket, finely meshed: large coplanar faces in x, y, z planes
    profile = np.array([[0, 0], [1, 0], [1, 0.2], [0.2, 0.2], [0.2, 1], [0, 1], [0, 0]], float)
    fine = np.concatenate(
        [np.linspace(a, b, 12, endpoint=False) for a, b in itertools.pairwise(profile)]
    )
    mesh = extrude_profile(np.vstack([fine, profile[-1:]]), 1.0, 12, "bracket")
    tree = build_hierarchy(mesh)
    ang = np.pi / 2
    noisy = np.array(
        [[np.cos(ang), 0.0, 1.0], [1.0, np.cos(ang), 0.0], [np.cos(ang), 1.0, np.cos(ang)]]
    )
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    assert (np.abs(noisy) > 0).sum() > 3  # the unsnapped components are there
    clean = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])
    v1, n1, rays = _shared(mesh, tree, noisy)
    v2, n2, _ = _shared(mesh, tree, clean)
    np.testing.assert_array_equal(n1, n2)
    np.testing.assert_array_equal(v1, v2)
    assert rays == int((mesh.area_normals @ clean.T > 0).sum())


@pytest.mark.parametrize("theta", [60.0, 70.0])
def test_stratified_vpa_of_a_small_groove_is_not_biased_by_the_launch_offset(theta):
    """A right-angled groove (falling face front-facing, rising face back-facing) 1/300 of the
    model's size: the rising face hides the falling one for s < s* = (sin θ − cos θ) /
    (sin θ + cos θ) of its extent from the crease. A sample at s meets the rising face after
    2s/(sin θ − cos θ), so a launch offset comparable to the groove lets the rays near the
    crease escape and overstate the groove's VPA."""
    v = np.array([[-1, 0, 1], [-1, 1, 1], [0, 0, 0], [0, 1, 0], [1, 0, 1], [1, 1, 1],
                  [300, 0, 0], [301, 0, 0], [300, 1, 0]], float)  # fmt: skip
    f = np.array([[0, 2, 3], [0, 3, 1], [2, 4, 5], [2, 5, 3], [6, 7, 8]])
    mesh = from_arrays(v, f, name="groove")
    tree = build_hierarchy(mesh)
    groove = next(c for c in range(tree.n_nodes) if set(tree.faces_of(c)) == {0, 1, 2, 3})
    t = np.radians(theta)
    w = np.array([[np.sin(t), 0.0, np.cos(t)]])
    s_star = (np.sin(t) - np.cos(t)) / (np.sin(t) + np.cos(t))
    exact = (mesh.area_normals[:2] @ w[0]).sum() * (1.0 - s_star)
    got = vpa(mesh, tree, w, estimator="stratified", samples=1024)[groove, 0]
    np.testing.assert_allclose(got, exact, rtol=0.01)


@pytest.mark.parametrize("gap", [6e-7, 1e-9])
def test_a_sheet_just_above_another_still_hides(gap):
    """Trap: a ray from the floor meets sheet A, then sheet B ``gap`` above it. B shares a
    deeper cluster with the floor than A does, so the floor face is hidden in {floor, B} only
    if the ray does not pass over B: a re-cast stepping past A did (a 2e-6·diagonal step at
    6e-7 on the Buddha, any step at 1e-9); one traversal whose filter sees every hit cannot."""
    sq = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    verts = np.concatenate([np.column_stack([sq * s, np.full(4, z)])
                            for s, z in [(1.0, -0.5), (0.8, 0.0), (0.8, gap)]])  # fmt: skip
    faces = np.concatenate([np.array([[0, 1, 2], [0, 2, 3]]) + 4 * k for k in range(3)])
    mesh = from_arrays(verts, faces, normalise=False)  # floor 0,1; A 2,3; B 4,5
    # nodes 6 = floor, 7 = A, 8 = B, 9 = {floor, B}, 10 = all: LCA(floor, B) is the deeper one
    tree = from_merges(6, [0, 2, 4, 6, 9], [1, 3, 5, 8, 7])
    v, n, _ = _shared(mesh, tree, np.array([[0, 0, 1.0]]), estimator="stratified", samples=16)
    _vn, nn, _ = vpa_naive(mesh, tree, np.array([[0, 0, 1.0]]), estimator="stratified", samples=16)
    np.testing.assert_array_equal(n, nn)
    # floor samples under the sheets (|x|, |y| < 0.4) are hidden in {floor, B}: 0.8² of 1.0
    centre = np.abs(sample_points(mesh, "stratified", 16)[:2, :, :2]).max(axis=2) < 0.4
    assert n[9, 0] == n[8, 0] + (~centre).sum()
    np.testing.assert_allclose(v[9, 0] - v[8, 0], 1.0 * (~centre).mean(), rtol=1e-12)


def test_bad_arguments_are_refused():
    mesh = teacup()
    tree = median_split_tree(mesh)
    with pytest.raises(HarnessError, match="unknown estimator 'corner'"):
        vpa(mesh, tree, DIRS16, estimator="corner")
    with pytest.raises(HarnessError, match="centroid estimator takes samples=1"):
        vpa(mesh, tree, DIRS16, samples=4)
    with pytest.raises(HarnessError, match="samples must be a positive integer"):
        vpa(mesh, tree, DIRS16, estimator="stratified", samples=0)
    with pytest.raises(HarnessError, match=r"dirs must be a \(D, 3\) array"):
        vpa(mesh, tree, np.zeros((4, 2)))
    with pytest.raises(HarnessError, match="dirs must be unit vectors"):
        vpa(mesh, tree, DIRS16 * 2)
    small = from_arrays(mesh.vertices, mesh.faces[:4])
    with pytest.raises(HarnessError, match="tree has 4 faces"):
        vpa(mesh, median_split_tree(small), DIRS16)
