"""Mesh intake: validation errors, per-face quantities, normalisation, checks."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import real_model_path

from harness import procedural
from harness.errors import HarnessError
from harness.mesh import check_mesh, dual_edges, from_arrays, load_mesh, triangulate

TRI = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]])


def test_face_quantities_of_a_right_triangle():
    m = from_arrays(TRI, [[0, 1, 2]], normalise=False)
    np.testing.assert_allclose(m.areas, [2.0])
    np.testing.assert_allclose(m.normals, [[0, 0, 1]])
    np.testing.assert_allclose(m.area_normals, [[0, 0, 2]])
    np.testing.assert_allclose(m.centroids, [[2 / 3, 2 / 3, 0]])


def test_normalisation_is_rotation_invariant_and_reversible():
    raw = procedural.hemisphere(normalise=False)
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    a = from_arrays(raw.vertices, raw.faces)
    b = from_arrays(raw.vertices @ q.T * 1e3 + 1e5, raw.faces)
    assert np.linalg.norm(a.vertices, axis=1).max() == pytest.approx(0.5)
    np.testing.assert_allclose(b.vertices, a.vertices @ q.T, atol=1e-9)
    np.testing.assert_allclose(b.to_model_units(b.vertices), raw.vertices @ q.T * 1e3 + 1e5)


def test_degenerate_face_has_zero_normal_not_nan():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]])
    m = from_arrays(v, [[0, 1, 2], [0, 1, 3]])
    assert np.isfinite(m.normals).all()
    assert m.areas[0] == 0.0
    assert check_mesh(m).degenerate_faces == 1


@pytest.mark.parametrize(
    ("vertices", "faces", "match"),
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), "empty mesh"),
        (TRI, np.zeros((0, 3), int), "empty mesh"),
        (np.array([[np.nan, 0, 0], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], "NaN or infinite"),
        (np.array([[np.inf, 0, 0], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], "NaN or infinite"),
        (TRI, [[0, 1, 3]], "outside 0..2"),
        (TRI, [[0.0, 1.0, 2.0]], "integer"),
    ],
)
def test_bad_arrays_raise_one_line_errors(vertices, faces, match):
    with pytest.raises(HarnessError, match=match) as info:
        from_arrays(vertices, np.asarray(faces), name="bad")
    assert "\n" not in str(info.value)
    assert str(info.value).startswith("bad:")


def test_bad_files(tmp_path):
    with pytest.raises(HarnessError, match="no such file"):
        load_mesh(tmp_path / "missing.ply")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(HarnessError, match="unknown mesh format"):
        load_mesh(tmp_path / "x.xyz")
    (tmp_path / "broken.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3")
    with pytest.raises(HarnessError, match=r"broken\.ply"):
        load_mesh(tmp_path / "broken.ply")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(HarnessError, match="empty mesh"):
        load_mesh(tmp_path / "empty.obj")
    (tmp_path / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(HarnessError, match="NaN"):
        load_mesh(tmp_path / "nan.obj")
    (tmp_path / "index.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(HarnessError, match=r"index\.off"):
        load_mesh(tmp_path / "index.off")


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".stl", ".off"])
def test_formats_round_trip_without_merging(tmp_path, suffix):
    import trimesh

    src = procedural.crinkled_sheet(8, 8, normalise=False)
    trimesh.Trimesh(src.vertices, src.faces, process=False).export(tmp_path / f"m{suffix}")
    m = load_mesh(tmp_path / f"m{suffix}", normalise=False)
    assert m.n_faces == src.n_faces
    np.testing.assert_allclose(m.triangles, src.triangles, atol=1e-6)


def test_quads_are_triangulated_with_mapping(tmp_path):
    (tmp_path / "quad.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\nv 2 1 0\nf 1 2 3 4\nf 2 5 6 3\n"
    )
    m = load_mesh(tmp_path / "quad.obj", normalise=False)
    assert m.n_faces == 4
    np.testing.assert_array_equal(m.source_face, [0, 0, 1, 1])
    np.testing.assert_allclose(m.areas.sum(), 2.0)
    faces, source = triangulate(np.array([[0, 1, 2, 3, 4]]))
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4]])
    np.testing.assert_array_equal(source, [0, 0, 0])


def test_checks_count_conditions():
    g = procedural.grid(2, 2, normalise=False)
    shifted = g.vertices + np.array([5.0, 0, 0])
    two = from_arrays(
        np.concatenate([g.vertices, shifted]), np.concatenate([g.faces, g.faces + len(g.vertices)])
    )
    r = check_mesh(two)
    assert (r.components, r.duplicate_faces, r.nonmanifold_edges) == (2, 0, 0)
    assert any("components" in w for w in r.warnings())
    dup = check_mesh(from_arrays(g.vertices, np.concatenate([g.faces, g.faces[:1]])))
    assert dup.duplicate_faces == 1 and dup.components == 1
    flipped = from_arrays(g.vertices, np.concatenate([g.faces[:1, ::-1], g.faces[1:]]))
    assert check_mesh(flipped).inconsistent_edges > 0
    fin = from_arrays(
        np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]),
        [[0, 1, 2], [1, 0, 3], [0, 1, 4]],
    )
    assert check_mesh(fin).nonmanifold_edges == 1
    pairs, _ = dual_edges(fin.faces)
    assert len(pairs) == 0  # no merge across an edge of valence 3


def test_dual_edges_of_a_closed_mesh():
    m = procedural.sphere(1)
    pairs, edge_vertices = dual_edges(m.faces)
    assert len(pairs) == 3 * m.n_faces // 2
    for (a, b), (u, w) in zip(pairs[:20], edge_vertices[:20], strict=True):
        assert {u, w} <= set(m.faces[a]) & set(m.faces[b])


def test_real_model_loads_with_its_face_count():
    m = load_mesh(real_model_path("teacup_newell_1040"))
    assert m.n_faces == 1040
    assert check_mesh(m).components == 2


def test_components_match_scipy_on_scattered_pieces():
    """The union-find count against scipy's connected components (the independent oracle),
    on 40 grids, two of them joined by a strip of three triangles, faces shuffled."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(3)
    g = procedural.grid(3, 3, normalise=False)
    verts, faces = [], []
    for k in range(40):
        verts.append(g.vertices + np.array([2.0 * k, 0, 0]))
        faces.append(g.faces + k * len(g.vertices))
    faces = np.concatenate(faces)
    glue = faces.max() + 1
    strip = [[0, 1, glue], [1, glue, 80], [glue, 80, 81]]  # grid 0's edge (0, 1), grid 5's
    faces = np.concatenate([faces, strip])[rng.permutation(len(faces) + 3)]
    mesh = from_arrays(np.concatenate([*verts, [[0.5, -1.0, 0.0]]]), faces)
    f = mesh.faces  # each half-edge's edge: its sorted vertex pair's row in np.unique
    half = np.sort(np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    inv = np.unique(half, axis=0, return_inverse=True)[1].ravel()
    face_id = np.repeat(np.arange(mesh.n_faces), 3)
    order = np.argsort(inv, kind="stable")
    same = inv[order][1:] == inv[order][:-1]
    a, b = face_id[order][:-1][same], face_id[order][1:][same]
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(mesh.n_faces, mesh.n_faces))
    expected, _ = connected_components(graph, directed=False)
    assert check_mesh(mesh).components == expected
    assert expected == 39


def _edge_report_oracle(faces: np.ndarray) -> tuple[int, int, int, int]:
    """Duplicate faces and boundary / non-manifold / inconsistently wound edges, counted with
    Python sets and dicts (the independent oracle of check_mesh's sorted runs)."""
    seen, dup = set(), 0
    for f in faces:
        key = tuple(sorted(int(v) for v in f))
        dup += key in seen
        seen.add(key)
    edges: dict[tuple[int, int], list[bool]] = {}
    for f in faces:
        for k in range(3):
            u, w = int(f[k]), int(f[(k + 1) % 3])
            edges.setdefault((min(u, w), max(u, w)), []).append(u < w)
    boundary = sum(len(v) == 1 for v in edges.values())
    nonmanifold = sum(len(v) > 2 for v in edges.values())
    inconsistent = sum(len(v) == 2 and v[0] == v[1] for v in edges.values())
    return dup, boundary, nonmanifold, inconsistent


def test_check_mesh_counts_match_an_oracle_on_broken_meshes():
    rng = np.random.default_rng(11)
    base = procedural.sphere(2)
    for trial in range(4):
        f = base.faces.copy()
        pick = rng.choice(len(f), 12, replace=False)
        f = np.concatenate([f, f[pick[:4]], f[pick[4:6]][:, ::-1]])  # duplicates, flipped too
        f[pick[6:9]] = f[pick[6:9]][:, ::-1]  # inconsistent winding
        f = np.delete(f, pick[9 + trial % 3 :], axis=0)  # holes
        m = from_arrays(base.vertices, f, normalise=False)
        r = check_mesh(m)
        got = (r.duplicate_faces, r.boundary_edges, r.nonmanifold_edges, r.inconsistent_edges)
        assert got == _edge_report_oracle(m.faces)
        assert got[0] >= 6 and got[2] > 0 and got[3] > 0
