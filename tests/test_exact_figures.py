"""Figures changed with the exact VPA work: Fig. 56's depth axis."""

from __future__ import annotations

import numpy as np
import pandas as pd

from harness import plots


def test_fig56_deep_hierarchy_panel_uses_a_log_depth_axis():
    """A fandisk-like panel (depth up to 1,142, error at the shallow levels) gets a log axis
    of depth + 1; a shallow one keeps the linear depth axis."""
    rng = np.random.default_rng(0)
    rows = []
    for model, max_depth in (("shallow", 12), ("deep", 1142)):
        for c in range(200):
            d = int(rng.integers(0, max_depth + 1))
            for b in ("upper", "lower"):
                rows.append((model, c, d, b, float(rng.random()) / (1 + d)))
    df = pd.DataFrame(rows, columns=["model", "cluster", "depth", "bound", "rms"])
    fig = plots.plot_rms_vs_depth(df)
    scales = {ax.get_title(): ax.get_xscale() for ax in fig.axes if ax.get_title()}
    assert scales == {"shallow": "linear", "deep": "log"}
    deep = next(ax for ax in fig.axes if ax.get_title() == "deep")
    assert deep.get_xlim()[0] <= 1.0  # the root (depth 0 → 1) is on the axis
    assert "log" in deep.get_xlabel()


def test_fig63_picks_a_flat_cluster_whose_bounds_differ_visibly(tmp_path):
    from experiments.fig63_64 import Fig63Params, run
    from harness.config import Config, DirectionsConfig

    cfg = Config(
        experiment="fig63_64",
        name="f",
        models=("procedural:teacup",),
        out=str(tmp_path),
        directions=DirectionsConfig(count=64, method="stratified"),
        params=Fig63Params(n_lat=9, n_lon=18),
    )
    out = run(cfg).parent
    s = pd.read_csv(out / "summary.csv")
    flat = s.iloc[0]
    gap = flat["mean (actual − lower)/A"] + flat["mean (upper − actual)/A"]
    assert gap > 0.02  # visibly apart (the cup bottom's were ~1e-16)
    assert flat["NUPA(−z)/A"] < 0.05 and (s["nesting violations"] == 0).all()
    assert 32 <= flat["faces"] <= 128


def test_largest_disagreements_are_the_largest_gaps():
    """The selection returns the k clusters (≥ min_faces) of largest max |other − exact| / A,
    each at the direction of that maximum, in decreasing order."""
    from harness.select import largest_disagreements

    rng = np.random.default_rng(3)
    ex = rng.random((40, 7))
    ot = ex + rng.normal(0, 0.1, ex.shape)
    area = rng.uniform(0.5, 2.0, 40)
    sizes = rng.integers(1, 40, 40)
    top = largest_disagreements(ex, ot, area, sizes, 5, min_faces=16)
    err = (ot - ex) / area[:, None]
    worst = np.abs(err).max(axis=1)
    worst[sizes < 16] = -1
    want = np.argsort(-worst, kind="stable")[:5]
    assert top["cluster"].tolist() == want.tolist()
    for r in top.itertuples():
        assert r.direction == int(np.argmax(np.abs(err[r.cluster])))
        assert r.error == err[r.cluster, r.direction]
    assert (np.diff(top["error"].abs()) <= 0).all()


def test_face_visible_fractions_sum_to_the_exact_vpa_of_the_cluster():
    """Σ a_f·ω · fraction over a cluster's faces is the exact engine's VPA of that cluster."""
    from harness.exact import exact_vpa
    from harness.exact_layers import face_visible_fraction
    from harness.hierarchy import build_hierarchy
    from harness.procedural import teacup

    m = teacup(10)
    t = build_hierarchy(m)
    dirs = np.array([[0.0, 0.6, 0.8], [0.6, 0.0, -0.8], [1.0, 0.0, 0.0]])
    ex = exact_vpa(m, t, dirs)
    big = [*[c for c in range(t.n_nodes) if t.sizes[c] >= 16][:12], t.root]
    for c in big:
        faces = t.faces_of(c)
        for k, w in enumerate(dirs):
            frac = face_visible_fraction(m, faces, w)
            assert ((frac >= 0) & (frac <= 1)).all()
            got = float((np.clip(m.area_normals[faces] @ w, 0, None) * frac).sum())
            assert abs(got - ex[c, k]) <= 1e-9 * m.areas[faces].sum()


def test_fig66_exact_draws_the_clusters_of_largest_disagreement(tmp_path):
    from experiments.fig66_exact import Fig66ExactParams, run
    from harness.config import Config, DirectionsConfig
    from harness.directions import sphere_directions
    from harness.exact import exact_vpa
    from harness.hierarchy import build_hierarchy
    from harness.procedural import teacup
    from harness.vpa import vpa

    cfg = Config(
        experiment="fig66_exact",
        name="f",
        models=("procedural:teacup",),
        out=str(tmp_path),
        directions=DirectionsConfig(count=36, method="stratified"),
        params=Fig66ExactParams(count=2, min_faces=16, every=4),
    )
    out = run(cfg).parent
    got = pd.read_csv(out / "disagreements.csv")
    assert (out / "fig66_exact_1.png").is_file() and len(got) == 2
    # independently: the largest |centroid − exact| / A over clusters of >= 16 faces
    m = teacup()
    t = build_hierarchy(m)
    dirs = sphere_directions(36, "stratified")[::4]
    err = np.abs(vpa(m, t, dirs, estimator="centroid") - exact_vpa(m, t, dirs))
    area = t.range_sums(m.areas)
    worst = np.where(t.sizes >= 16, err.max(axis=1) / area, -1.0)
    assert got["cluster"].iloc[0] == int(np.argmax(worst))
    assert abs(abs(got["(centroid − exact) / A"].iloc[0]) - worst.max()) < 1e-12
