"""Fig. 65: upper-bound strategies (OBB samples, AABB samples, projected OBB) vs cos θ.

For the small and large clusters of the pipe stand-ins (Fig. 61's pair,
:func:`harness.select.choose_pair`), error = (upper − NUPA) / A over
many directions. Unoccluded (no rays).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments import common
from harness import plots, select
from harness.config import Config, register_experiment
from harness.directions import sphere_directions
from harness.report import qualitative


@dataclass(frozen=True)
class Fig65Params(common.PairParams):
    """Selection (:class:`~experiments.common.PairParams`, as in fig60_62), profile
    directions; ``strategies``: upper-bound estimator names."""

    profile_dirs: int = 2000
    actual: str = "nupa"
    strategies: tuple[str, ...] = ("upper_obb", "upper_aabb", "projected_box")


@register_experiment("fig65", Fig65Params)
def run(config: Config) -> Path:
    p: Fig65Params = config.params
    rep = common.start(config, "Fig. 65: upper-bound strategies compared")
    dirs = sphere_directions(p.profile_dirs, "fibonacci")
    skipped: list[str] = []
    frames, done, align = [], [], []
    for m, flat, anc, _ in common.chosen_pairs(config, skipped, "fig65"):
        ids = np.array([flat, anc])
        v = select.chosen_cluster_areas(m.attrs, dirs, ids, (p.actual, *p.strategies))
        cos = select.cos_to_up(m.attrs, ids, dirs)
        for row, (label, c) in enumerate((("small", flat), ("large", anc))):
            for s in p.strategies:
                frames.append(
                    pd.DataFrame(
                        {
                            **common.cluster_columns(m, c, label),
                            "cos_theta": cos[row],
                            "strategy": s,
                            "error": (v[s][row] - v[p.actual][row]) / m.attrs.A[c],
                        }
                    )
                )
        for label, c in (("small", flat), ("large", anc)):
            align.append(
                {
                    "model": m.spec,
                    "label": label,
                    "cluster": c,
                    "n_faces": int(m.tree.sizes[c]),
                    "box/world alignment": float(np.abs(m.attrs.frame[c]).max(axis=1).mean()),
                }
            )
        done.append(m)
    df = common.write_frames(
        rep, skipped, frames, "strategies", estimator=f"actual {p.actual}", ndirs=len(dirs)
    )
    if df is None:
        return rep.write()
    rep.text(
        f"Clusters: Fig. 61's pair (`harness.select`: small flat with ≥ {p.min_faces} faces, "
        f"ancestor with ≥ {p.ancestor_factor:g}× the faces). {len(dirs)} Fibonacci directions; "
        "error = (upper bound − NUPA) / A. `projected_box` bounds the VPA, not the NUPA, so "
        "its error may be negative.\n\n" + common.tree_note(done)
    )
    rep.figure(
        plots.plot_error_vs_cos(
            df,
            hue="strategy",
            title="Different approaches to the upper bound",
            ylabel="(upper bound − NUPA) / cluster area",
        ),
        "fig65",
        "Fig. 65: upper-bound error vs cos θ for OBB samples, AABB samples and the projected "
        "OBB, small and large pipe stand-in clusters.",
    )
    means = df.groupby(["model", "label", "strategy"])["error"].mean().unstack("strategy")
    behind = (
        df[df["cos_theta"] < -0.5]
        .groupby(["model", "label", "strategy"])["error"]
        .mean()
        .unstack("strategy")
    )
    table = means.add_prefix("mean ").join(behind.add_prefix("behind (cos<−0.5) ")).reset_index()
    rep.table(table, "Mean error / A per strategy", csv="summary")
    rep.table(
        pd.DataFrame(align),
        "Chosen clusters; alignment = mean over the box axes of their largest |world component| "
        "(1 = the OBB is an axis-aligned box, so OBB and AABB samples coincide)",
    )
    obb, aabb, box = p.strategies[:3]
    large = means.xs("large", level="label")
    small = means.xs("small", level="label")
    rep.claim(
        "“For the large cluster, both sampled approaches clearly outperform the projected "
        "bounding box approach, and the oriented sample approach is marginally better than the "
        "axis-aligned one.”",
        "; ".join(
            f"{mod}: {r[obb]:.4f} / {r[aabb]:.4f} / {r[box]:.4f}" for mod, r in large.iterrows()
        )
        + f" ({obb} / {aabb} / {box})",
        qualitative(
            bool(((large[obb] <= large[aabb]) & (large[aabb] < large[box])).all()),
            f"order {obb} ≤ {aabb} < {box} holds in "
            f"{((large[obb] <= large[aabb]) & (large[aabb] < large[box])).sum()} of "
            f"{len(large)} models",
        ),
    )
    rep.claim(
        "“For the small, more planar cluster, the oriented sample strategy does much better than "
        "the axis-aligned one … The projected bounding box approach deals particularly badly "
        "with angles ‘behind’ the small cluster.”",
        "; ".join(f"{mod}: {r[obb]:.4f} / {r[aabb]:.4f}" for mod, r in small.iterrows())
        + f" ({obb} / {aabb}); behind: "
        + "; ".join(
            f"{mod}: {r[box]:.4f} ({box})"
            for mod, r in behind.xs("small", level="label").iterrows()
        ),
        qualitative(
            bool((small[obb] < small[aabb]).all()),
            f"{obb} < {aabb} in {(small[obb] < small[aabb]).sum()} of {len(small)} models",
        ),
    )
    return rep.write()
