"""Figs. 63, 64: projected area over the sphere, ω·PA(ω), for a flat and a curved cup cluster.

The clusters: a nearly flat one whose bounds differ visibly (:func:`visible_flat`) and its
less planar ancestor with ≥ ``ancestor_factor``× the faces ("cup side").
Directions are a latitude-longitude grid in each cluster's own box frame, so
box z (its best-fit plane normal) is up in every plot. Actual = NUPA
(unoccluded).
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


@dataclass(frozen=True)
class Fig63Params:
    """Selection as in fig60_62; ``n_lat`` × ``n_lon`` grid; estimator names."""

    min_faces: int = 32
    ancestor_factor: float = 4.0
    n_lat: int = 37
    n_lon: int = 72
    actual: str = "nupa"
    lower: str = "supa"
    upper: str = "upper_obb"


def surfaces(m: common.Prepared, label: str, c: int, p: Fig63Params) -> pd.DataFrame:
    """Tidy grid values of actual, lower and upper for cluster ``c`` (box-frame directions)."""
    local = select.latlong_directions(p.n_lat, p.n_lon)
    flat = local.reshape(-1, 3)
    world = flat @ m.attrs.frame[c]  # rows of frame are the box axes
    v = select.chosen_cluster_areas(m.attrs, world, np.array([c]), (p.actual, p.lower, p.upper))
    i, j = np.divmod(np.arange(len(flat)), local.shape[1])
    names = {
        p.actual: f"actual ({p.actual})",
        p.lower: f"lower ({p.lower})",
        p.upper: f"upper ({p.upper})",
    }
    return pd.concat(
        [
            pd.DataFrame(
                {
                    "model": m.spec,
                    "cluster": c,
                    "label": label,
                    "i": i,
                    "j": j,
                    "x": flat[:, 0],
                    "y": flat[:, 1],
                    "z": flat[:, 2],
                    "quantity": names[q],
                    "estimator": q,
                    "value": v[q][0],
                }
            )
            for q in (p.actual, p.lower, p.upper)
        ],
        ignore_index=True,
    )


def visible_flat(m: common.Prepared, dirs: np.ndarray, p: Fig63Params) -> int:
    """A nearly flat cluster whose bounds differ visibly (as the thesis's Fig. 63): of the
    clusters with ``min_faces``..4·``min_faces`` faces and hardly any back lobe (NUPA along
    box −z below 5% of the area), the one with the largest RMS width (upper − lower)/A over
    ``dirs``. (A cluster with the smallest error, e.g. the cup's planar bottom, draws three
    coinciding surfaces.)"""
    r = select.rms_bound_errors(m.attrs, dirs)
    size = m.tree.sizes
    back = m.attrs.nupa_obb[:, 5] / np.maximum(m.attrs.A, 1e-300)
    ok = (size >= p.min_faces) & (size <= 4 * p.min_faces) & (back < 0.05)
    if not ok.any():
        ok = size >= p.min_faces
    width = np.where(ok, np.nan_to_num(r["rms_width"], nan=-1.0), -1.0)
    return int(np.argmax(width))


@register_experiment("fig63_64", Fig63Params)
def run(config: Config) -> Path:
    p: Fig63Params = config.params
    rep = common.start(config, "Figs. 63, 64: projected area functions over the sphere")
    skipped: list[str] = []
    m = next(common.models(config, skipped, "fig63_64"), None)
    if not common.skipped_note(rep, skipped, m is not None):
        return rep.write()
    flat = visible_flat(m, common.directions(config), p)
    anc = select.grown_ancestor(m.tree, flat, p.ancestor_factor)
    rep.text(
        f"Model `{m.spec}` (the first of {', '.join(config.models)} found). Clusters: the "
        f"nearly flat one ({p.min_faces}–{4 * p.min_faces} faces, back lobe < 5% of its area) "
        f"with the widest bounds (RMS (upper − lower)/A); its ancestor with ≥ "
        f"{p.ancestor_factor:g}× the faces). Grid {p.n_lat} × {p.n_lon} in the cluster's box "
        "frame; surfaces are ω·PA(ω), so a lobe's extent along ω is the projected area seen "
        "from ω.\n\n" + common.tree_note([m])
    )
    rows = []
    for stem, label, c, fig in (
        ("fig63", "nearly flat", flat, "63"),
        ("fig64", "curved (cup side)", anc, "64"),
    ):
        df = surfaces(m, label, c, p)
        rep.csv(df, stem)
        title = (
            f"Fig. {fig}: {m.spec}, {label}: cluster {c}, {m.tree.sizes[c]} faces, "
            f"depth {m.tree.depth[c]}"
        )
        rep.figure(plots.plot_pa_surfaces(df, title=title), stem, title)
        wide = df.pivot_table(index=["i", "j"], columns="estimator", values="value")
        A = float(m.attrs.A[c])
        rows.append(
            {
                "figure": fig,
                "cluster": c,
                "faces": int(m.tree.sizes[c]),
                "NUPA(−z)/A": float(m.attrs.nupa_obb[c, 5] / A),
                "mean (actual − lower)/A": float((wide[p.actual] - wide[p.lower]).mean() / A),
                "mean (upper − actual)/A": float((wide[p.upper] - wide[p.actual]).mean() / A),
                "nesting violations": int(
                    (
                        (wide[p.lower] > wide[p.actual] + 1e-12 * A)
                        | (wide[p.actual] > wide[p.upper] + 1e-12 * A)
                    ).sum()
                ),
            }
        )
    s = pd.DataFrame(rows)
    rep.table(s, "Fit of the bounds over the grid", csv="summary")
    rep.claim(
        "“The sixth lobe, corresponding to the sixth area sample, is non-existent, due to the "
        "zero projected area behind this cluster. The final image … shows how closely the two "
        "bounds enclose the actual projected area.” (Fig. 63)",
        f"NUPA along −z / A = {s['NUPA(−z)/A'][0]:.3g}; {s['nesting violations'][0]} grid "
        "directions where lower ≤ actual ≤ upper fails",
        qualitative(
            bool(s["NUPA(−z)/A"][0] < 0.01 and s["nesting violations"][0] == 0),
            "no back lobe and nested" if s["NUPA(−z)/A"][0] < 0.01 else "a back lobe",
        ),
    )
    lo, up = s["mean (actual − lower)/A"][1], s["mean (upper − actual)/A"][1]
    rep.claim(
        "“While the upper bound is much looser for this cluster, … the lower bound still gives "
        "a surprisingly good fit to the function.” (Fig. 64)",
        f"curved cluster: mean lower-bound error {lo:.4f}·A, upper-bound error {up:.4f}·A",
        qualitative(bool(lo < up), f"lower error {up / lo:.1f}× smaller" if lo > 0 else "exact"),
    )
    return rep.write()
