"""Face cluster hierarchy (harness.hierarchy) and the stage cache (harness.cache)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import real_model_path

from harness import procedural
from harness.cache import cache_path, content_key
from harness.config import HierarchyConfig
from harness.hierarchy import build_hierarchy, cached_hierarchy
from harness.merge_costs import (
    cluster_moments,
    dual_graph,
    face_moments,
    merge_cost,
    smallest_eigenvalue_sym3,
)
from harness.mesh import Mesh, from_arrays, load_mesh
from harness.tree import ClusterTree


def rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def canonical(tree: ClusterTree) -> set[frozenset[int]]:
    """The tree up to node ids: the face sets of all internal clusters."""
    return {frozenset(tree.faces_of(c).tolist()) for c in range(tree.n_faces, tree.n_nodes)}


def boundary_length(mesh: Mesh, faces: np.ndarray) -> float:
    """Perimeter of a face set: total length of edges used by exactly one of its faces."""
    f = mesh.faces[faces]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    b = u[cnt == 1]
    return float(np.linalg.norm(mesh.vertices[b[:, 0]] - mesh.vertices[b[:, 1]], axis=1).sum())


def shape_stats(mesh: Mesh, tree: ClusterTree, lo: int = 32, hi: int = 128):
    """Mean bounding-rectangle aspect ratio and mean irregularity P²/(16 A) (1 = a square)
    of the clusters with lo..hi faces of a grid in (nearly) the z = 0 plane."""
    aspect, irregular = [], []
    for c in range(tree.n_faces, tree.n_nodes):
        if lo <= tree.sizes[c] <= hi:
            faces = tree.faces_of(c)
            pts = mesh.vertices[mesh.faces[faces]].reshape(-1, 3)[:, :2]
            ext = pts.max(axis=0) - pts.min(axis=0)
            aspect.append(ext.max() / ext.min())
            irregular.append(boundary_length(mesh, faces) ** 2 / (16 * mesh.areas[faces].sum()))
    return float(np.mean(aspect)), float(np.mean(irregular))


@pytest.fixture(scope="module")
def bunny_crop():
    m = load_mesh(real_model_path("stanford_bunny_69k"), normalise=False)
    d = np.linalg.norm(m.centroids - m.centroids[1000], axis=1)
    return m.vertices, m.faces[np.sort(np.argsort(d)[:3000])]


# ---- structure ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mesh",
    [procedural.teacup(), procedural.grid(12, 12, bumps=0.01), procedural.sphere(2)],
    ids=["teacup", "bumpy_grid", "sphere"],
)
def test_tree_structure(mesh):
    t = build_hierarchy(mesh)
    F, C = mesh.n_faces, 2 * mesh.n_faces - 1
    assert t.n_nodes == C
    np.testing.assert_array_equal(np.sort(t.order), np.arange(F))  # each face in one leaf
    leaves = np.arange(F)
    np.testing.assert_array_equal(t.end[leaves] - t.start[leaves], 1)
    np.testing.assert_array_equal(t.order[t.start[leaves]], leaves)
    inner = np.arange(F, C)
    L, R = t.left[inner], t.right[inner]
    np.testing.assert_array_equal(t.start[L], t.start[inner])
    np.testing.assert_array_equal(t.end[L], t.start[R])
    np.testing.assert_array_equal(t.end[R], t.end[inner])
    np.testing.assert_array_equal(t.parent[L], inner)
    np.testing.assert_array_equal(t.parent[R], inner)
    assert (L < inner).all() and (R < inner).all()
    np.testing.assert_array_equal(t.depth[:-1], t.depth[t.parent[:-1]] + 1)
    assert t.parent[-1] == -1 and t.depth[-1] == 0
    assert not t.joined.any()  # one connected manifold component


def test_sums_match_direct_loops():
    mesh = procedural.teacup()
    t = build_hierarchy(mesh)
    S, A = t.range_sums(mesh.area_normals), t.range_sums(mesh.areas)
    for c in [0, mesh.n_faces, mesh.n_faces + 500, t.root - 3, t.root]:
        s, a = np.zeros(3), 0.0
        for f in t.faces_of(c):
            s += mesh.area_normals[f]
            a += mesh.areas[f]
        np.testing.assert_allclose(S[c], s, rtol=1e-12, atol=1e-12 * a)
        np.testing.assert_allclose(A[c], a, rtol=1e-12)


def test_closed_sphere_root_sum_normal_vanishes_and_flat_patch_has_full_length():
    sphere = procedural.sphere(3)
    t = build_hierarchy(sphere)
    S, A = t.range_sums(sphere.area_normals), t.range_sums(sphere.areas)
    assert np.linalg.norm(S[t.root]) < 1e-12 * A[t.root]
    flat = procedural.grid(10, 10)
    t = build_hierarchy(flat)
    S, A = t.range_sums(flat.area_normals), t.range_sums(flat.areas)
    np.testing.assert_allclose(np.linalg.norm(S, axis=1), A, rtol=1e-12)


def test_single_face_is_one_node():
    m = from_arrays(np.eye(3), np.array([[0, 1, 2]]))
    t = build_hierarchy(m)
    assert t.n_nodes == 1 and t.root == 0 and t.depth[0] == 0


def test_degenerate_faces_do_not_break_the_costs():
    """Zero-area faces (repeated vertex) must not inject NaN/inf: the tree stays complete."""
    g = procedural.grid(6, 6, bumps=0.01)
    f = g.faces.copy()
    f[[3, 17], 2] = f[[3, 17], 1]  # two slivers of zero area
    m = from_arrays(g.vertices, f)
    rows = face_moments(m)
    assert np.isfinite(rows).all()
    t = build_hierarchy(m)
    np.testing.assert_array_equal(np.sort(t.order), np.arange(m.n_faces))


# ---- greedy order against an independent reference ---------------------------------------


def reference_merges(mesh: Mesh) -> list[frozenset[frozenset[int]]]:
    """Plain-Python greedy contraction: recompute every cost each step, merge the cheapest."""
    rows = {f: r for f, r in enumerate(face_moments(mesh))}
    members = {f: frozenset([f]) for f in range(mesh.n_faces)}
    nbr: dict[int, dict[int, float]] = {f: {} for f in range(mesh.n_faces)}
    pairs, length = dual_graph(mesh)
    for (a, b), ell in zip(pairs.tolist(), length, strict=True):
        nbr[a][b] = nbr[b][a] = ell
    merges = []
    while True:
        cand = [
            (merge_cost(rows[a], rows[b], ell)[0], a, b)
            for a in nbr
            for b, ell in nbr[a].items()
            if a < b
        ]
        if not cand:
            return merges
        _, a, b = min(cand)
        merges.append(frozenset([members[a], members[b]]))
        row = rows[a] + rows[b]
        row[-1] = rows[a][-1] + rows[b][-1] - 2 * nbr[a][b]
        rows[a], members[a] = row, members[a] | members[b]
        del nbr[a][b], nbr[b][a]
        for x, ell in nbr.pop(b).items():
            del nbr[x][b]
            nbr[a][x] = nbr[x][a] = nbr[a].get(x, 0.0) + ell
        del rows[b], members[b]


def test_merge_order_matches_brute_force_greedy():
    mesh = procedural.grid(5, 6, bumps=0.02, seed=3)
    t = build_hierarchy(mesh)
    got = [
        frozenset(
            [frozenset(t.faces_of(t.left[c]).tolist()), frozenset(t.faces_of(t.right[c]).tolist())]
        )
        for c in range(mesh.n_faces, t.n_nodes)
    ]
    assert got == reference_merges(mesh)


# ---- cost terms --------------------------------------------------------------------------


def test_smallest_eigenvalue_matches_eigvalsh():
    rng = np.random.default_rng(5)
    for scale in [1e-6, 1.0, 1e3]:
        for _ in range(200):
            m = rng.standard_normal((3, 3)) * scale
            m = m + m.T
            got = smallest_eigenvalue_sym3(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2])
            want = np.linalg.eigvalsh(m)[0]
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * scale)
    # repeated and zero eigenvalues
    assert smallest_eigenvalue_sym3(2.0, 0.0, 0.0, 2.0, 0.0, 2.0) == 2.0
    np.testing.assert_allclose(
        smallest_eigenvalue_sym3(1.0, 0.0, 0.0, 1.0, 0.0, 0.0), 0.0, atol=1e-15
    )


def fit_of_points(points: np.ndarray) -> float:
    """Fit term of an explicit point set: covariance's smallest eigenvalue / N via numpy."""
    n = len(points)
    z = points.T @ points - np.outer(points.sum(0), points.sum(0)) / n
    return np.linalg.eigvalsh(z)[0] / n


def test_fit_term_planar_is_zero_and_matches_numpy():
    flat = procedural.grid(4, 4, bumps=0.0)
    rows = face_moments(flat)
    _, fit, orient, _ = merge_cost(rows[:10].sum(0), rows[10:].sum(0), 0.0)
    assert abs(fit) < 1e-15 and abs(orient) < 1e-15
    bumpy = procedural.grid(4, 4, bumps=0.05, seed=2)
    rows = face_moments(bumpy)
    a, b = np.arange(0, 12), np.arange(12, 32)
    _, fit, _, _ = merge_cost(rows[a].sum(0), rows[b].sum(0), 0.0)
    corners = bumpy.triangles.reshape(-1, 3)  # every corner of every face, as accumulated
    np.testing.assert_allclose(fit, fit_of_points(corners), rtol=1e-9)
    assert fit > 1e-6
    # a known point set: a box of corners ±(3, 2, 1)/10 has covariance diag(9, 4, 1)/100 per point
    pts = np.array([[x, y, z] for x in (-3, 3) for y in (-2, 2) for z in (-1, 1)]) / 10.0
    np.testing.assert_allclose(fit_of_points(pts), 0.01, rtol=1e-12)
    row = np.zeros(25)  # the same set as accumulated moments (N, Σp, Σppᵀ)
    row[0], row[1:4] = len(pts), pts.sum(0)
    row[4:10] = (pts.T @ pts)[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    np.testing.assert_allclose(merge_cost(row, np.zeros(25), 0.0)[1], 0.01, rtol=1e-12)


def test_orientation_term_matches_direct_formula():
    mesh = procedural.teacup()
    faces = np.arange(40, 140)
    row = cluster_moments(mesh, faces)
    _, _, orient, _ = merge_cost(row, np.zeros_like(row), 0.0)
    n, a = mesh.normals[faces], mesh.areas[faces]
    nbar = n.sum(0) / np.linalg.norm(n.sum(0))
    want = (np.sqrt(a) * (1 - n @ nbar) ** 2).sum() / a.sum()
    np.testing.assert_allclose(orient, want, rtol=1e-8)
    assert want > 1e-4


def test_shape_term_and_cluster_perimeter():
    mesh = procedural.grid(2, 2, size=2.0, normalise=False)  # unit cells, two right triangles each
    rows = face_moments(mesh)
    # cell k is faces k and k + 4 (see procedural._quad_grid); cells 0 and 2 share an edge
    sq1, sq2 = cluster_moments(mesh, [0, 4]), cluster_moments(mesh, [2, 6])
    np.testing.assert_allclose(sq1[-1], 4.0)
    np.testing.assert_allclose(boundary_length(mesh, np.array([0, 4])), 4.0)
    tri = rows[0]
    np.testing.assert_allclose(tri[-1], 2 + np.sqrt(2))
    # two triangles into a square: γ 16 from (2+√2)²/0.5
    _, _, _, shape = merge_cost(rows[0], rows[4], np.sqrt(2))
    np.testing.assert_allclose(shape, (16 - (2 + np.sqrt(2)) ** 2 / 0.5) / 16)
    # two squares into a 2x1 rectangle: γ = 36 / 2
    _, _, _, shape = merge_cost(sq1, sq2, 1.0)
    np.testing.assert_allclose(shape, (18 - 16) / 18)


# ---- the shape term makes compact clusters ------------------------------------------------


def test_shape_term_gives_near_square_clusters_on_a_planar_grid():
    """Heights of 1e-5 break the exact ties of a flat grid (fit and orientation are then
    negligible, so shape decides). Without the shape term the clusters are ragged."""
    g = procedural.grid(32, 32, bumps=1e-5)
    aspect, irregular = shape_stats(g, build_hierarchy(g))
    _, irregular0 = shape_stats(g, build_hierarchy(g, HierarchyConfig(shape=0.0)))
    assert aspect <= 2.0
    assert irregular <= 1.5
    assert irregular0 >= 2.0 * irregular


# ---- invariance --------------------------------------------------------------------------


def assert_same_tree_rotated_and_scaled(vertices, faces):
    ref = canonical(build_hierarchy(from_arrays(vertices, faces)))
    for seed in (0, 1):
        rot = canonical(build_hierarchy(from_arrays(vertices @ rotation(seed).T, faces)))
        assert rot == ref
    scaled = canonical(build_hierarchy(from_arrays(vertices * 3.7 + 0.25, faces)))
    assert scaled == ref


def test_rotation_and_scale_invariance_bumpy_grid():
    g = procedural.grid(30, 30, bumps=0.01, normalise=False)
    assert_same_tree_rotated_and_scaled(g.vertices, g.faces)


@pytest.mark.real
def test_rotation_and_scale_invariance_real_scan(bunny_crop):
    """A 3000-face crop of the bunny: no exact ties, so the tree is identical up to ids."""
    assert_same_tree_rotated_and_scaled(*bunny_crop)


def test_tie_rich_flat_grid_rotated_keeps_statistics():
    """A regular flat grid has exact cost ties, broken by rounding-level differences that
    depend on orientation, so trees differ. What holds (measured: max depth 587-856 over
    rotations, irregularity of 32-128-face clusters 1.13-1.19): every grid cell's two
    triangles merge first, depths agree within a factor 2, cluster shape within 15%."""
    g = procedural.grid(32, 32)
    stats = []
    for R in [np.eye(3), rotation(0), rotation(1), rotation(2)]:
        t = build_hierarchy(from_arrays(g.vertices @ R.T, g.faces))
        assert t.n_nodes == 2 * g.n_faces - 1
        first = [frozenset([t.left[c], t.right[c]]) for c in range(g.n_faces, g.n_faces + 1024)]
        cells = {frozenset([f, f + 1024]) for f in range(1024)}  # _quad_grid's two triangles
        assert set(first) == cells
        stats.append((t.depth.max(), *shape_stats(g, t)))
    depth, _, irregular = np.array(stats).T
    assert depth.max() <= 2 * depth.min()
    assert irregular.max() <= 1.15 * irregular.min()


# ---- forests -----------------------------------------------------------------------------


def disjoint(*meshes: Mesh) -> Mesh:
    verts, faces, off = [], [], 0
    for i, m in enumerate(meshes):
        verts.append(m.vertices + np.array([2.0 * i, 0, 0]))
        faces.append(m.faces + off)
        off += len(m.vertices)
    return from_arrays(np.concatenate(verts), np.concatenate(faces))


def test_two_components_are_joined_at_the_top():
    a, b = procedural.grid(6, 6, bumps=0.01), procedural.grid(4, 4, bumps=0.01, seed=1)
    t = build_hierarchy(disjoint(a, b))
    assert t.joined[t.root] and t.joined.sum() == 1
    tops = {
        frozenset(t.faces_of(t.left[t.root]).tolist()),
        frozenset(t.faces_of(t.right[t.root]).tolist()),
    }
    fa = a.n_faces
    assert tops == {frozenset(range(fa)), frozenset(range(fa, fa + b.n_faces))}


def test_roots_join_smallest_area_first():
    big, mid, small = (procedural.grid(n, n, size=n / 4, normalise=False) for n in (6, 4, 2))
    t = build_hierarchy(disjoint(big, mid, small))
    assert t.joined.sum() == 2 and t.joined[-2:].all()
    first = t.n_nodes - 2  # joins the two smallest: mid and small
    n_big, n_mid = big.n_faces, mid.n_faces
    assert set(t.faces_of(first).tolist()) == set(range(n_big, n_big + n_mid + small.n_faces))
    assert t.right[t.root] == first or t.left[t.root] == first


def test_contraction_tables_in_int32_and_int64_give_the_same_merges():
    """``_contract`` keeps its tables in int32 below 2³¹ half-edges: the same merges, joins
    included, as in int64 (a model of three components with a face on its own)."""
    from harness.hierarchy import _contract

    lone = from_arrays(np.eye(3), np.array([[0, 1, 2]]))
    mesh = disjoint(procedural.teacup(), procedural.grid(4, 4, bumps=0.01, seed=1), lone)
    pairs, length = dual_graph(mesh)
    eu, ev = pairs[:, 0].copy(), pairs[:, 1].copy()
    runs = [
        _contract(face_moments(mesh), eu, ev, length.copy(), 1.0, 1.0, 1.0, index_dtype=dtype)
        for dtype in (np.int32, np.int64)
    ]
    assert runs[0][2].sum() == 2
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


# ---- cache -------------------------------------------------------------------------------


def test_cache_hit_miss_and_corrupt_entry(tmp_path):
    mesh = procedural.grid(8, 8, bumps=0.01)
    t1, loaded1 = cached_hierarchy(mesh, cache_dir=tmp_path)
    t2, loaded2 = cached_hierarchy(mesh, cache_dir=tmp_path)
    assert (loaded1, loaded2) == (False, True)
    for k, v in t1.arrays().items():
        np.testing.assert_array_equal(getattr(t2, k), v)
    _, loaded3 = cached_hierarchy(mesh, HierarchyConfig(shape=0.5), cache_dir=tmp_path)
    assert not loaded3
    assert len(list((tmp_path / "hierarchy").glob("*.npz"))) == 2
    for p in (tmp_path / "hierarchy").glob("*.npz"):
        p.write_bytes(b"not an npz")
    t4, loaded4 = cached_hierarchy(mesh, cache_dir=tmp_path)
    assert not loaded4
    np.testing.assert_array_equal(t4.order, t1.order)
    assert cached_hierarchy(mesh, cache_dir=tmp_path)[1]


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path))
    assert cache_path("rays", "abc", ".npz") == tmp_path / "rays" / "abc.npz"
    mesh = procedural.grid(3, 3)
    assert not cached_hierarchy(mesh)[1]
    assert cached_hierarchy(mesh)[1]


def test_content_key_distinguishes_values_types_and_shapes():
    x = np.arange(6.0)
    keys = {
        content_key(x),
        content_key(x.reshape(2, 3)),
        content_key(x.astype(np.float32)),
        content_key(x, 1.0),
        content_key(x, 1),
        content_key(x, "1.0"),
        content_key(HierarchyConfig()),
        content_key(HierarchyConfig(fit=2.0)),
    }
    assert len(keys) == 8
    assert content_key(x, HierarchyConfig()) == content_key(x.copy(), HierarchyConfig())
    with pytest.raises(TypeError, match="cannot hash a object"):
        content_key(object())


# ---- command line and experiment ---------------------------------------------------------


def test_cluster_command_writes_tree_sums_and_boxes(tmp_path, monkeypatch, capsys):
    from harness.cli import main
    from harness.tree import load_tree

    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    out = tmp_path / "teacup.npz"
    assert main(["cluster", "procedural:teacup", "--out", str(out), "--shape", "0.5"]) == 0
    assert "cached: no" in capsys.readouterr().out
    assert main(["cluster", "procedural:teacup", "--shape", "0.5"]) == 0
    assert "cached: yes" in capsys.readouterr().out
    mesh = procedural.teacup()
    tree = build_hierarchy(mesh, HierarchyConfig(shape=0.5))
    np.testing.assert_array_equal(load_tree(out).order, tree.order)
    with np.load(out) as z:
        np.testing.assert_allclose(z["A"], tree.range_sums(mesh.areas), rtol=1e-12)
        np.testing.assert_allclose(z["S"], tree.range_sums(mesh.area_normals), atol=1e-12)
        assert z["frame"].shape == (tree.n_nodes, 3, 3)
        assert z["half_extents"].shape == z["center"].shape == (tree.n_nodes, 3)
    assert main(["cluster", "procedural:teacup", "--out", str(tmp_path / "x.txt")]) == 2
    assert "must be a .npz file" in capsys.readouterr().err


def test_hierarchy_experiment_writes_table(tmp_path, monkeypatch):
    import pandas as pd

    from harness.config import EXPERIMENTS, config_from_dict

    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "cache"))
    raw = {
        "experiment": "hierarchy",
        "name": "h",
        "out": str(tmp_path),
        "models": ["procedural:teacup", "no_such_model_xyz"],
    }
    cfg = config_from_dict(raw)
    out = EXPERIMENTS["hierarchy"][1](cfg)
    df = pd.read_csv(out / "hierarchy.csv")
    assert list(df["model"]) == ["procedural:teacup"]  # the missing model is skipped
    assert df["nodes"][0] == 2 * 1012 - 1 and not df["cached"][0]
    assert 0 < df["balance"][0] <= 1
    df2 = pd.read_csv(EXPERIMENTS["hierarchy"][1](cfg) / "hierarchy.csv")
    assert df2["cached"][0] and df2["max_depth"][0] == df["max_depth"][0]


def test_nonmanifold_edge_gives_no_dual_edge():
    """Three triangles on one edge (a 'book' of three pages): no merges across it, so the
    three faces are separate roots joined by area."""
    v = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0.5], [0, 1, 0.5], [-1, -1, 0.5]], float)
    m = from_arrays(v, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]))
    assert len(dual_graph(m)[0]) == 0
    t = build_hierarchy(m)
    assert t.joined[3:].all() and t.n_nodes == 5


def _moments_oracle(mesh: Mesh) -> np.ndarray:
    """Independent oracle: :func:`face_moments` as plain vectorised numpy."""
    t, n, a = mesh.triangles, mesh.normals, mesh.areas
    w = np.sqrt(a)
    sym6 = ([0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2])
    out = np.empty((mesh.n_faces, 25))
    out[:, 0] = 3.0
    out[:, 1:4] = t.sum(axis=1)
    out[:, 4:10] = np.einsum("fki,fkj->fij", t, t)[:, sym6[0], sym6[1]]
    out[:, 10], out[:, 11:14] = w, w[:, None] * n
    out[:, 14:20] = (w[:, None, None] * n[:, :, None] * n[:, None, :])[:, sym6[0], sym6[1]]
    out[:, 20:23], out[:, 23] = n, a
    out[:, 24] = np.linalg.norm(t - np.roll(t, 1, axis=1), axis=2).sum(axis=1)
    return out


def _dual_graph_oracle(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Independent oracle: :func:`dual_graph` from a dict of each edge's faces (lengths
    summed in edge order)."""
    faces_of: dict[tuple[int, int], list[int]] = {}
    for f, tri in enumerate(mesh.faces.tolist()):
        for k in range(3):
            edge = (min(tri[k], tri[k - 2]), max(tri[k], tri[k - 2]))
            faces_of.setdefault(edge, []).append(f)
    total: dict[tuple[int, int], float] = {}
    v = mesh.vertices
    for (a, b), fs in sorted(faces_of.items()):
        if len(fs) == 2:
            dx, dy, dz = (v[a] - v[b]).tolist()
            pair = (min(fs), max(fs))
            total[pair] = total.get(pair, 0.0) + np.sqrt((dx * dx + dy * dy) + dz * dz)
    pairs = sorted(total)
    return np.array(pairs, np.int64).reshape(-1, 2), np.array([total[p] for p in pairs])


def test_face_moments_and_dual_graph_are_their_oracles_bit_for_bit():
    """The compiled face moments and dual graph equal plain formulas bit for bit, on a closed
    model, an open bumpy grid with zero-area slivers, a 'book' with a non-manifold edge and a
    doubled triangle (one face pair across two edges, their lengths summed)."""
    g = procedural.grid(6, 6, bumps=0.01)
    f = g.faces.copy()
    f[[3, 17], 2] = f[[3, 17], 1]
    book = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0.5], [0, 1, 0.5], [-1, -1, 0.5]], float)
    meshes = [
        procedural.teacup(),
        from_arrays(g.vertices, f),
        from_arrays(book, np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [1, 3, 2]])),
        from_arrays(book, np.array([[0, 1, 2], [2, 1, 0], [0, 3, 1]])),
    ]
    for mesh in meshes:
        got, want = face_moments(mesh), _moments_oracle(mesh)
        np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))
        (pairs, length), (want_pairs, want_length) = dual_graph(mesh), _dual_graph_oracle(mesh)
        np.testing.assert_array_equal(pairs, want_pairs)
        np.testing.assert_array_equal(length.view(np.uint64), want_length.view(np.uint64))
    # the doubled triangle: edge 0-1 has three faces (no dual edge), the other two edges
    # join faces 0 and 1 into one dual edge with both lengths
    pairs, length = dual_graph(meshes[3])
    assert pairs.tolist() == [[0, 1]]
    v = meshes[3].vertices  # (normalised)
    want = np.linalg.norm(v[1] - v[2]) + np.linalg.norm(v[0] - v[2])
    np.testing.assert_allclose(length, [want], rtol=1e-12)
