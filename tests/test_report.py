"""Plot functions, the Markdown report writer and the cluster selection rules."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from cluster_trees import chain_tree, median_split_tree
from matplotlib.figure import Figure

from harness import plots, select
from harness.attributes import compute_attributes
from harness.directions import sphere_directions
from harness.errors import HarnessError
from harness.hierarchy import build_hierarchy
from harness.procedural import grid, hemisphere
from harness.report import Report, markdown_table, verdict


def _texts(fig: Figure) -> str:
    parts = [fig.get_suptitle(), *(t.get_text() for t in fig.texts)]
    for ax in fig.axes:
        parts += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
    return " | ".join(parts)


@pytest.fixture(scope="module")
def rms_frame() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for model in ("cup", "pipe"):
        for c in range(40):
            d = int(rng.integers(0, 10))
            for b in ("upper", "lower"):
                rows.append((model, c, d, b, float(rng.random()), "supa/upper_obb"))
    return pd.DataFrame(rows, columns=["model", "cluster", "depth", "bound", "rms", "estimator"])


def test_rms_vs_depth_has_titles_labels_and_legend(rms_frame):
    fig = plots.plot_rms_vs_depth(rms_frame)
    text = _texts(fig)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 2
    assert [ax.get_title() for ax in axes] == ["cup", "pipe"]
    assert "node depth" in text and "cluster area" in text
    assert "supa/upper_obb" in text  # estimator in the caption
    labels = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert len(labels) == 2
    # The mean line per depth is the data's mean.
    line = axes[0].get_lines()[0]
    sub = rms_frame[(rms_frame.model == "cup") & (rms_frame.bound == "upper")]
    np.testing.assert_allclose(line.get_ydata(), sub.groupby("depth")["rms"].mean().to_numpy())


def test_error_vs_cos_runs_front_to_back():
    cos = np.linspace(-1, 1, 50)
    df = pd.DataFrame(
        {
            "model": "m",
            "cluster": np.repeat([3, 7], 100),
            "label": np.repeat(["small flat", "ancestor"], 100),
            "cos_theta": np.tile(np.concatenate([cos, cos]), 2),
            "bound": np.tile(np.repeat(["upper", "lower"], 50), 2),
            "error": np.tile(np.concatenate([1 - cos**2, np.abs(cos)]), 2),
        }
    )
    fig = plots.plot_error_vs_cos(df)
    ax = fig.axes[0]
    assert ax.get_xlim() == (1.0, -1.0)
    assert "small flat" in ax.get_title() and "cos θ" in ax.get_xlabel()
    assert len(ax.get_legend().get_texts()) == 2


def test_pa_surfaces_one_3d_panel_per_quantity_plus_nested():
    dirs = select.latlong_directions(7, 8)
    rows = []
    for q, f in (("nupa", lambda z: np.abs(z)), ("supa", lambda z: np.maximum(z, 0))):
        for i in range(dirs.shape[0]):
            for j in range(dirs.shape[1]):
                x, y, z = dirs[i, j]
                rows.append((i, j, x, y, z, q, float(f(z))))
    df = pd.DataFrame(rows, columns=["i", "j", "x", "y", "z", "quantity", "value"])
    fig = plots.plot_pa_surfaces(df, title="t")
    assert len(fig.axes) == 3
    assert all(ax.name == "3d" for ax in fig.axes)
    assert [ax.get_title() for ax in fig.axes] == ["nupa", "supa", "all nested"]
    with pytest.raises(HarnessError, match="has 62 of 63 nodes"):
        plots.plot_pa_surfaces(df.iloc[1:])


def test_exception_views_marks_offending_faces():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0.1], [1, 0, 0.1], [0, 1, 0.1]]])
    df = pd.DataFrame(tri.reshape(2, 9), columns=[f"{a}{k}" for k in range(3) for a in "xyz"])
    df["face"] = [0, 1]
    df["offending"] = [True, False]
    fig = plots.plot_exception_views(df, (np.array([0, 0, 1.0]), np.array([1.0, 0, 0])))
    colls = fig.axes[0].collections
    red = (colls[0].get_facecolors()[:, 0] > 0.8) & (colls[0].get_facecolors()[:, 1] < 0.2)
    assert red.sum() == 1
    assert "1 of 2 faces" in _texts(fig)


def test_plot_rejects_missing_columns(rms_frame):
    with pytest.raises(HarnessError, match=r"lacks column\(s\) rms"):
        plots.plot_rms_vs_depth(rms_frame.drop(columns="rms"))


def test_markdown_table_and_verdict():
    df = pd.DataFrame({"model": ["a", "b"], "pct": [0.5, np.nan]})
    md = markdown_table(df, ".2f").splitlines()
    assert md[0] == "| model | pct |"
    assert md[1] == "| --- | ---: |"
    assert md[2] == "| a | 0.50 |" and md[3] == "| b | — |"
    assert verdict(0.50, 0.52, rel_tol=0.1).startswith("reproduced")
    v = verdict(1.04, 0.52, rel_tol=0.1, unit="%")
    assert v.startswith("differs by +0.52%") and "×2.00" in v


def test_report_writes_table_figure_and_verdict(tmp_path, rms_frame):
    rep = Report(tmp_path / "exp", "Title")
    rep.table(pd.DataFrame({"x": [1, 2]}), caption="cap", csv="tab")
    rep.figure(plots.plot_rms_vs_depth(rms_frame), "fig", "A figure")
    rep.claim("Buddha 0.52 %", "0.61 %", verdict(0.61, 0.52, rel_tol=0.1))
    path = rep.write()
    text = path.read_text()
    assert "| x |" in text and "| 1 |" in text
    assert "> **Thesis:** Buddha 0.52 %" in text and "> **Verdict:** differs by +0.09" in text
    assert "![A figure](fig.png)" in text
    for name in ("fig.png", "fig.pdf", "tab.csv"):
        assert (tmp_path / "exp" / name).stat().st_size > 0
    saved = json.loads((tmp_path / "exp" / "verdicts.json").read_text())
    assert saved["verdicts"][0][0] == "Buddha 0.52 %"


def test_minimal_clusters_are_minimal_and_disjoint():
    tree = chain_tree(40, rng=1)
    mesh = grid(8, 8)
    for t, n in ((tree, 5), (median_split_tree(mesh), 6)):
        ids = select.minimal_clusters(t, n)
        sizes = t.sizes
        assert (sizes[ids] >= n).all()
        kids = ids[t.left[ids] >= 0]
        assert (sizes[t.left[kids]] < n).all() and (sizes[t.right[kids]] < n).all()
        faces = np.concatenate([t.faces_of(c) for c in ids])
        assert len(np.unique(faces)) == len(faces)


def test_small_flat_and_ancestors_follow_their_rules():
    tree = median_split_tree(grid(8, 8))
    rng = np.random.default_rng(3)
    err = rng.random(tree.n_nodes)
    cand = select.minimal_clusters(tree, 4)
    err[cand[0]] = 0.0  # exactly planar: skipped
    c = select.small_flat(tree, err, 4)
    assert c in cand and c != cand[0]
    assert err[c] == err[cand[1:]].min()
    a = select.ancestor(tree, c, 2)
    assert tree.depth[a] == tree.depth[c] - 2
    g = select.grown_ancestor(tree, c, 4.0)
    assert tree.sizes[g] >= 4 * tree.sizes[c]
    assert select.ancestor(tree, c, 100) == tree.root
    with pytest.raises(HarnessError, match="no non-planar cluster with >= 4 faces"):
        select.small_flat(tree, np.zeros(tree.n_nodes), 4)


def test_largest_exceptions_rule():
    df = pd.DataFrame(
        {
            "cluster": [1, 2, 3, 4, 5],
            "faces": [8, 16, 40, 20, 30],
            "dx_max": [0.9, 0.1, 0.3, 0, 0.3],
        }
    )
    top = select.largest_exceptions(df, 2)
    assert top["cluster"].tolist() == [3, 5]
    assert (top["faces"] >= 16).all()


def test_rms_errors_vanish_for_a_plane_and_upper_bound_holds():
    d = sphere_directions(100)
    flat = grid(6, 6)
    r = select.rms_bound_errors(compute_attributes(flat, build_hierarchy(flat)), d)
    np.testing.assert_allclose(r["rms_lower"], 0.0, atol=1e-12)
    np.testing.assert_allclose(r["rms_upper"], 0.0, atol=1e-12)
    hemi = hemisphere(4, 12)
    tree = build_hierarchy(hemi)
    r = select.rms_bound_errors(compute_attributes(hemi, tree), d)
    assert r["upper_violations"].sum() == 0 and r["lower_violations"].sum() == 0
    assert r["rms_width"][tree.root] > 0.05  # a hemisphere is far from flat
    np.testing.assert_allclose(r["rms_lower"][: hemi.n_faces], 0.0, atol=1e-12)


def test_latlong_directions_closed_unit_grid():
    g = select.latlong_directions(5, 6)
    assert g.shape == (5, 7, 3)
    np.testing.assert_allclose(np.linalg.norm(g, axis=-1), 1.0)
    np.testing.assert_allclose(g[:, 0], g[:, -1], atol=1e-15)
    np.testing.assert_allclose(g[0, :, 2], 1.0)


def test_cluster_submesh_vpa_matches_the_whole_model_engine():
    """VPA is self-occlusion only: a cluster alone gives the same VPA as inside the model."""
    from harness.procedural import teacup
    from harness.vpa import vpa

    mesh = teacup()
    tree = build_hierarchy(mesh)
    d = sphere_directions(9)
    whole = vpa(mesh, tree, d, threads=1)
    for c in (tree.root, int(select.minimal_clusters(tree, 40)[0])):
        faces = tree.faces_of(c)
        np.testing.assert_allclose(
            select.cluster_vpa(mesh, faces, d, "centroid", 1), whole[c], rtol=1e-12, atol=1e-15
        )
        vis = select.face_visibility(mesh, faces, d[4])
        seen = (mesh.area_normals[faces] @ d[4]).clip(0)[vis].sum()
        np.testing.assert_allclose(seen, whole[c, 4], rtol=1e-12, atol=1e-15)


def test_ff_width_plot_skips_zero_area_clusters():
    df = pd.DataFrame({"model": "m", "depth": [0, 1, 1, 2], "width": [0.5, 0.2, np.nan, 0.1]})
    fig = plots.plot_ff_width_vs_depth(df)
    counts = fig.axes[0].collections[0].get_array()
    assert np.nansum(np.asarray(counts, float)) == 3
