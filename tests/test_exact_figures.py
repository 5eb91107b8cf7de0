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
