"""Figs. 60–62: bound error vs cos θ to the box up axis for two chosen clusters per model.

Clusters by :mod:`harness.select`: "small flat" (minimal cluster with ≥ N
faces and the least RMS lower-bound error, not exactly planar) and its "less
planar ancestor" (nearest ancestor with ≥ ``ancestor_factor`` × the faces).
Unoccluded quantities (no rays): actual = NUPA.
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
class Fig60Params(common.PairParams):
    """Selection (:class:`~experiments.common.PairParams`), profile directions, estimator
    names.

    ``cup_models`` go in Fig. 60, the others (pipe stand-ins) in Figs. 61, 62.
    """

    profile_dirs: int = 2000
    upper: str = "upper_obb"
    lower: str = "supa"
    actual: str = "nupa"
    cup_models: tuple[str, ...] = ("teacup_newell_1040", "procedural:teacup")


def profiles(m: common.Prepared, pair: dict[str, int], dirs: np.ndarray, p) -> pd.DataFrame:
    """Tidy per-(cluster, direction, bound) errors / A for the chosen clusters."""
    ids = np.array(list(pair.values()))
    v = select.chosen_cluster_areas(m.attrs, dirs, ids, (p.upper, p.lower, p.actual))
    cos = select.cos_to_up(m.attrs, ids, dirs)
    area = m.attrs.A[ids][:, None]
    errs = {
        "upper": (v[p.upper] - v[p.actual]) / area,
        "lower": (v[p.actual] - v[p.lower]) / area,
        "width": (v[p.upper] - v[p.lower]) / area,
    }
    frames = []
    for row, (label, c) in enumerate(pair.items()):
        for bound, e in errs.items():
            frames.append(
                pd.DataFrame(
                    {
                        **common.cluster_columns(m, c, label),
                        "direction": np.arange(len(dirs)),
                        "cos_theta": cos[row],
                        "bound": bound,
                        "error": e[row],
                    }
                )
            )
    return pd.concat(frames, ignore_index=True)


def _band(df: pd.DataFrame, lo: float, hi: float) -> float:
    a = df["cos_theta"].abs()
    return float(df.loc[(a >= lo) & (a <= hi), "error"].mean())


@register_experiment("fig60_62", Fig60Params)
def run(config: Config) -> Path:
    p: Fig60Params = config.params
    rep = common.start(config, "Figs. 60–62: bound error against direction for chosen clusters")
    dirs = sphere_directions(p.profile_dirs, "fibonacci")
    skipped: list[str] = []
    frames, chosen, done = [], [], []
    for m, flat, anc, r in common.chosen_pairs(config, skipped, "fig60_62"):
        pair = {"small flat": flat, "less planar ancestor": anc}
        frames.append(profiles(m, pair, dirs, p))
        for label, c in pair.items():
            chosen.append(
                {
                    "model": m.spec,
                    "label": label,
                    "cluster": c,
                    "depth": int(m.tree.depth[c]),
                    "n_faces": int(m.tree.sizes[c]),
                    "rms lower / A": float(r["rms_lower"][c]),
                    "rms upper / A": float(r["rms_upper"][c]),
                }
            )
        done.append(m)
    df = common.write_frames(
        rep,
        skipped,
        frames,
        "profiles",
        estimator=f"lower {p.lower}, upper {p.upper}, actual {p.actual}",
        ndirs=len(dirs),
    )
    if df is None:
        return rep.write()
    rep.text(
        f"Clusters chosen by `harness.select` (rules in its docstring): small flat = minimal "
        f"cluster with ≥ {p.min_faces} faces with the least RMS lower-bound error over "
        f"{config.directions.count} directions (not exactly planar); ancestor = nearest "
        f"ancestor with ≥ {p.ancestor_factor:g}× its faces. Profiles over {len(dirs)} "
        "Fibonacci directions; errors are divided by the cluster's area.\n\n"
        + common.tree_note(done)
    )
    rep.table(pd.DataFrame(chosen), "Chosen clusters", csv="chosen")
    cups = df[df["model"].isin(p.cup_models)]
    pipes = df[~df["model"].isin(p.cup_models)]
    for sub, stem, what in ((cups, "fig60", "cup"), (pipes, "fig61", "pipe stand-in")):
        if sub.empty:
            continue
        rep.figure(
            plots.plot_error_vs_cos(sub, title=f"Error in the bounds for the {what} clusters"),
            stem,
            f"Fig. {stem[3:]}: error in the bounds (upper − lower, and each bound's share) vs "
            f"cos θ for the {what} clusters.",
        )
    width = df[df["bound"] == "width"].groupby(["model", "label"])["error"].mean().unstack()
    flatter = width["small flat"] < width["less planar ancestor"]
    rep.claim(
        "“While the error curve is large for the less directional clusters, for the smaller "
        "clusters it flattens out considerably.” (Figs. 60, 61)",
        "mean (upper − lower)/A over directions: "
        + ", ".join(
            f"{mod}: {row['small flat']:.4f} (small) vs {row['less planar ancestor']:.4f}"
            for mod, row in width.iterrows()
        ),
        qualitative(
            bool(flatter.all()),
            f"smaller for the small cluster in {flatter.sum()} of {len(flatter)} models",
        ),
    )
    small = pipes[(pipes["label"] == "small flat") & pipes["bound"].isin(["upper", "lower"])]
    if small.empty:
        return rep.write()
    rep.figure(
        plots.plot_error_vs_cos(small, title="Upper and lower bound error, small pipe clusters"),
        "fig62",
        "Fig. 62: upper- and lower-bound error vs cos θ for the small flat pipe stand-in clusters.",
    )
    rows = []
    for mod, s in small.groupby("model"):
        lo, up = s[s["bound"] == "lower"], s[s["bound"] == "upper"]
        rows.append(
            {
                "model": mod,
                "lower, side-on |cos|<0.25": _band(lo, 0, 0.25),
                "lower, front/back |cos|>0.9": _band(lo, 0.9, 1),
                "upper, 0.3<|cos|<0.8": _band(up, 0.3, 0.8),
                "upper, |cos|>0.95": _band(up, 0.95, 1),
            }
        )
    bands = pd.DataFrame(rows)
    rep.table(bands, "Mean error / A in bands of |cos θ| (small flat clusters)", csv="bands")
    side = bands["lower, side-on |cos|<0.25"] > bands["lower, front/back |cos|>0.9"]
    rep.claim(
        "“The lower bound tends to be accurate both immediately in front of and behind the "
        "cluster, and most inaccurate side-on.” (Fig. 62)",
        "see the band table",
        qualitative(
            bool(side.all()), f"side-on error larger in {side.sum()} of {len(side)} models"
        ),
    )
    mid = bands["upper, 0.3<|cos|<0.8"] > bands["upper, |cos|>0.95"]
    rep.claim(
        "“The upper bound, on the other hand, has greatest error outside this side-on region, "
        "although its error also goes to zero … at the front, side and back.” (Fig. 62)",
        "see the band table",
        qualitative(
            bool(mid.all()),
            f"oblique error larger than front/back in {mid.sum()} of {len(mid)} models",
        ),
    )
    return rep.write()
