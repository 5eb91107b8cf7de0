"""Figs. 56, 57: RMS error of the projected-area bounds over all directions vs node depth.

Unoccluded quantities only (no rays): actual = NUPA, lower = SUPA, upper =
the six-sample OBB interpolation (``upper_obb``, a rigorous NUPA bound).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments import common
from harness import plots, select
from harness.config import Config, register_experiment
from harness.report import qualitative

RHO = "Spearman ρ(depth, rms width)"


@dataclass(frozen=True)
class Fig56Params:
    """``upper``/``lower``/``actual``: estimator names; ``block``: directions per block."""

    upper: str = "upper_obb"
    lower: str = "supa"
    actual: str = "nupa"
    block: int = 64
    top_levels: int = 5


@register_experiment("fig56_57", Fig56Params)
def run(config: Config) -> Path:
    p: Fig56Params = config.params
    rep = common.start(config, "Figs. 56, 57: bound error over the whole hierarchy")
    dirs = common.directions(config)
    skipped: list[str] = []
    frames, summary, done = [], [], []
    for m in common.models(config, skipped, "fig56_57"):
        r = select.rms_bound_errors(m.attrs, dirs, p.upper, p.lower, p.actual, p.block)
        t = m.tree
        base = pd.DataFrame(
            {
                "model": m.spec,
                "cluster": np.arange(t.n_nodes),
                "depth": t.depth,
                "n_faces": t.sizes,
                "area": m.attrs.A,
                "joined": t.joined,
            }
        )
        for bound in ("upper", "lower", "width"):
            frames.append(base.assign(bound=bound, rms=r[f"rms_{bound}"]))
        internal = (t.left >= 0) & ~t.joined
        rho = pd.Series(t.depth[internal]).corr(
            pd.Series(r["rms_width"][internal]), method="spearman"
        )
        top = internal & (t.depth <= p.top_levels)
        summary.append(
            {
                "model": m.spec,
                "faces": m.mesh.n_faces,
                "max depth": int(t.depth.max()),
                "median rms upper": float(np.median(r["rms_upper"][internal])),
                "median rms lower": float(np.median(r["rms_lower"][internal])),
                RHO: float(rho),
                "lower tighter (% of internal)": 100
                * float(np.mean(r["rms_lower"][internal] < r["rms_upper"][internal])),
                f"exact lower, depth ≤ {p.top_levels}": int((top & (r["rms_lower"] <= 1e-9)).sum()),
                "upper violations": int(r["upper_violations"].sum()),
                "lower violations": int(r["lower_violations"].sum()),
            }
        )
        done.append(m)
    if not common.skipped_note(rep, skipped, bool(frames)):
        return rep.write()
    df = pd.concat(frames, ignore_index=True)
    df["estimator"] = f"lower {p.lower}, upper {p.upper}, actual {p.actual}"
    df["ndirs"] = len(dirs)
    rep.csv(df, "rms_by_cluster")
    s = pd.DataFrame(summary)
    rep.text(
        f"{len(dirs)} {config.directions.method} directions; per cluster the RMS over directions "
        f"of (upper − actual) and (actual − lower), divided by the cluster's area. Actual = "
        f"`{p.actual}`, lower = `{p.lower}`, upper = `{p.upper}`. No rays.\n\n"
        + common.tree_note(done)
    )
    rep.table(s, "Summary per model (internal, non-joining clusters)", csv="summary")
    rep.figure(
        plots.plot_rms_vs_depth(df, ("upper", "lower")),
        "fig56",
        "Fig. 56: RMS upper- and lower-bound error vs node depth (root = 0).",
    )
    rep.claim(
        "“As we would hope, the error over all directions decreases with depth for both "
        "objects.” (Fig. 56)",
        ", ".join(f"{a}: ρ = {b:+.2f}" for a, b in zip(s["model"], s[RHO], strict=True)),
        qualitative(
            bool((s[RHO] < 0).all()),
            "Spearman rank correlation of depth with the RMS bound width is negative for every "
            "model"
            if (s[RHO] < 0).all()
            else "not negative for every model",
        ),
    )
    rep.figure(
        plots.plot_rms_vs_depth(df, ("lower",), title="Error in the lower bound (SUPA) only"),
        "fig57",
        "Fig. 57: RMS lower-bound (SUPA) error vs node depth.",
    )
    tighter = s["lower tighter (% of internal)"]
    rep.claim(
        "“Of the lower and upper bounds, the lower seems to provide a better fit to the actual "
        "projected area.” (Fig. 57)",
        ", ".join(f"{a}: {b:.0f} %" for a, b in zip(s["model"], tighter, strict=True))
        + " of internal clusters have the smaller RMS error in the lower bound",
        qualitative(
            bool((tighter > 50).all()),
            "majority for every model"
            if (tighter > 50).all()
            else "not a majority for every model",
        ),
    )
    exact = s[f"exact lower, depth ≤ {p.top_levels}"]
    rep.claim(
        "“For the pipes model, even at the highest levels of the hierarchy the lower bound for "
        "some clusters is exact.” (Fig. 57 caption)",
        ", ".join(f"{a}: {b}" for a, b in zip(s["model"], exact, strict=True))
        + f" clusters at depth ≤ {p.top_levels} with RMS lower error ≤ 1e-9",
        qualitative(
            bool((exact > 0).any()),
            "exact clusters near the root in " + ", ".join(s["model"][exact > 0])
            if (exact > 0).any()
            else "no model has an exact cluster near the root",
        ),
    )
    rep.text(
        "Sanity: the upper bound `upper_obb` is a theorem for the NUPA (Eq. 49) and SUPA ≤ NUPA "
        "always; the violation columns count (cluster, direction) pairs on the wrong side by "
        "more than 1e-12·A and must be 0."
    )
    return rep.write()
