"""Table 4: SUPA/VPA bounds exceptions on the 100k statues, beside the thesis's numbers.

Per model: :func:`harness.pipeline.run_exceptions` (the streamed Table 4
statistics) with the centroid estimator, and optionally the stratified one on
a subset of models. Then, for the largest exceptions, the winding-number
diagnosis (:func:`harness.winding.diagnose_exceptions`) and a re-measurement
with a converging estimator on the cluster alone
(:func:`harness.select.cluster_vpa`); and the internal form factor bounds
(:func:`harness.formfactor.form_factors`) over a smaller direction set.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from experiments import common
from harness import plots, select
from harness.config import Config, VpaConfig, register_experiment
from harness.directions import sphere_directions
from harness.formfactor import form_factors, summarize_form_factors
from harness.pipeline import run_exceptions, table4_frame
from harness.report import verdict
from harness.stats import threshold_label
from harness.winding import diagnose_exceptions

#: The thesis's Table 4 (percentages at Δx > 0, 0.001, 0.01; avg. max; largest max ≥ 16 faces).
THESIS = {
    "happy_buddha_100k": ("Buddha", (0.52, 0.44, 0.20), 0.0043, 0.066),
    "dragon_100k": ("Dragon", (0.38, 0.32, 0.14), 0.0034, 0.087),
    "isis_94k": ("Isis", (0.24, 0.18, 0.05), 0.0015, 0.068),
}


@dataclass(frozen=True)
class Table4Params:
    """Extra estimators, diagnosis and form-factor settings.

    ``stratified_models`` also run with ``[vpa] estimator = "stratified"`` and
    ``stratified_samples`` per face. The ``diagnose`` largest exceptions per
    model (clusters with ≥ ``min_faces`` faces, each at its worst direction)
    get the winding diagnosis and a ``converge_samples``-per-face stratified
    VPA. Form factors use ``ff_directions`` stratified directions
    (0 skips them).
    """

    stratified_models: tuple[str, ...] = ()
    stratified_samples: int = 4
    diagnose: int = 100
    min_faces: int = 16
    converge_samples: int = 16
    ff_directions: int = 100
    rel_tol: float = 0.25


def _worst_pairs(clusters: pd.DataFrame, k: int, min_faces: int) -> pd.DataFrame:
    top = select.largest_exceptions(clusters, k, min_faces)
    return pd.DataFrame(
        {
            "cluster": top["cluster"].to_numpy(),
            "direction": top["dx_argmax"].to_numpy(),
            "faces": top["faces"].to_numpy(),
            "dx": top["dx_max"].to_numpy(),
        }
    )


def _diagnosis(m: common.Prepared, clusters, dirs, p: Table4Params, eps: float) -> pd.DataFrame:
    pairs = _worst_pairs(clusters, p.diagnose, p.min_faces)
    if pairs.empty:
        return pairs
    diag = diagnose_exceptions(m.mesh, m.tree, pairs, dirs, samples=0)
    supa = np.einsum("ij,ij->i", m.attrs.S[pairs["cluster"]], dirs[pairs["direction"]])
    conv = []
    for c, k in tqdm(
        zip(pairs["cluster"], pairs["direction"], strict=True),
        total=len(pairs),
        desc=f"{m.spec} re-measure",
        unit="exc",
        leave=False,
    ):
        v = select.cluster_vpa(
            m.mesh, m.tree.faces_of(c), dirs[[k]], "stratified", p.converge_samples
        )[0]
        conv.append(v)
    diag["dx_converged"] = (np.maximum(supa, 0) - np.asarray(conv)) / m.attrs.A[pairs["cluster"]]
    diag["disappears"] = diag["dx_converged"] <= eps
    diag.insert(0, "model", m.spec)
    return diag


@register_experiment("table4", Table4Params)
def run(config: Config) -> Path:
    p: Table4Params = config.params
    rep = common.start(config, "Table 4: SUPA as a lower bound on the VPA")
    dirs = common.directions(config)
    thr = config.stats.thresholds
    labels = [threshold_label(t) for t in thr]
    strat_cfg = dataclasses.replace(
        config,
        vpa=VpaConfig("stratified", p.stratified_samples, config.vpa.seed, config.vpa.threads),
    )
    skipped: list[str] = []
    summaries, cluster_frames, diags, ffs, done = [], [], [], [], []
    for m in common.models(config, skipped, "table4"):
        s, clusters, _ = run_exceptions(m.mesh, config, tree=m.tree)
        s["model"] = m.spec
        summaries.append(s)
        clusters["model"] = m.spec
        cluster_frames.append(clusters)
        if m.spec in p.stratified_models:
            s2, _, _ = run_exceptions(m.mesh, strat_cfg, tree=m.tree)
            s2["model"] = m.spec
            summaries.append(s2)
        diags.append(_diagnosis(m, clusters, dirs, p, config.stats.eps))
        if p.ff_directions:
            ff = form_factors(
                m.mesh, m.tree, sphere_directions(p.ff_directions), threads=config.vpa.threads
            )
            ff["model"] = m.spec
            ffs.append(ff)
        done.append(m)
    common.skipped_note(rep, skipped)
    if not summaries:
        rep.text("No model could be loaded.")
        return rep.write()
    table = table4_frame(summaries, thr)
    rep.csv(table, "table4")
    rep.csv(pd.concat(cluster_frames, ignore_index=True), "clusters")
    rep.text(
        f"{len(dirs)} {config.directions.method} directions; every cluster; Δx = (SUPA − VPA)/A; "
        f"thresholds {', '.join(labels)} (an exception when Δx > t + {config.stats.eps:g}). "
        "VPA estimator `centroid` = the thesis's (one ray per face centre)"
        + (
            f"; `stratified` with {p.stratified_samples} samples per face on "
            + ", ".join(p.stratified_models)
            if p.stratified_models
            else ""
        )
        + ". “All nodes” counts every (cluster, direction) pair including single-face leaves "
        "(never exceptions); “internal” leaves them out. avg max (all) averages max(Δx_max, 0) "
        "over all clusters, (exc) over clusters with an exception at the first threshold.\n\n"
        + common.tree_note(done)
    )
    rows = []
    for r in table.to_dict("records"):
        name, pct, avg, big = THESIS.get(r["model"], ("—", (np.nan,) * 3, np.nan, np.nan))
        for src, vals in (
            (
                f"measured, all nodes ({r['estimator']})",
                [r[f"pct_gt_{t}"] for t in labels]
                + [r["avg_max_all"], r[f"max_ge{config.stats.min_faces}"]],
            ),
            (
                f"measured, internal ({r['estimator']})",
                [r[f"pct_internal_gt_{t}"] for t in labels] + [r["avg_max_exc"], np.nan],
            ),
        ):
            rows.append(
                {
                    "model": r["model"],
                    "source": src,
                    **dict(
                        zip(
                            [f"% Δx>{t}" for t in labels] + ["avg max", "max (≥16 f)"],
                            vals,
                            strict=True,
                        )
                    ),
                }
            )
        if name != "—" and r["estimator"] == "centroid":
            rows.append(
                {
                    "model": r["model"],
                    "source": f"thesis ({name})",
                    **dict(
                        zip(
                            [f"% Δx>{t}" for t in labels] + ["avg max", "max (≥16 f)"],
                            [*pct, avg, big],
                            strict=True,
                        )
                    ),
                }
            )
    side = pd.DataFrame(rows)
    rep.table(
        side,
        "Table 4 side by side with the thesis (internal avg max = over clusters with an exception)",
        csv="table4_vs_thesis",
    )
    bars = side.melt(
        id_vars=["model", "source"],
        value_vars=[f"% Δx>{t}" for t in labels],
        var_name="threshold",
        value_name="percent",
    )
    bars["threshold"] = bars["threshold"].str.replace("% Δx>", "").astype(float)
    rep.figure(
        plots.plot_exception_rates(bars),
        "table4_bars",
        "Table 4 as bars: exception percentages, measured and the thesis's.",
    )
    for r in table[table["estimator"] == "centroid"].to_dict("records"):
        if r["model"] not in THESIS:
            continue
        name, pct, avg, big = THESIS[r["model"]]
        got = ", ".join(f"{r[f'pct_gt_{t}']:.2f}" for t in labels)
        gin = ", ".join(f"{r[f'pct_internal_gt_{t}']:.2f}" for t in labels)
        rep.claim(
            f"{name}: {pct[0]:.2f}% / {pct[1]:.2f}% / {pct[2]:.2f}% exceptions, avg. max "
            f"{avg}, largest max {big} (Table 4)",
            f"all nodes {got} %, internal {gin} %; avg max {r['avg_max_all']:.4f} (all) / "
            f"{r['avg_max_exc']:.4f} (exc); largest max {r[f'max_ge{config.stats.min_faces}']:.3f}",
            f"Δx>0 all nodes: {verdict(r['pct_gt_0'], pct[0], p.rel_tol, unit='%')}; "
            f"Δx>0.01: {verdict(r[f'pct_gt_{labels[-1]}'], pct[2], p.rel_tol, unit='%')}; "
            f"largest max: {verdict(r[f'max_ge{config.stats.min_faces}'], big, p.rel_tol)}",
        )
    top01 = table[f"pct_gt_{labels[-1]}"].max()
    rep.claim(
        f"“No model has more than 0.2% exceptions where Δx > {labels[-1]}.”",
        f"largest over models (all nodes): {top01:.3f} %",
        "reproduced" if top01 <= 0.2 else f"differs ({top01:.3f} % > 0.2 %)",
    )
    rep.heading("Why the numbers differ")
    rep.text(
        "* **Models.** The thesis's Buddha and Dragon were Stanford scans simplified to 100,000 "
        "triangles by its author; ours are third-party 100k simplifications (tools not stated), "
        "and Isis is a 93,820-triangle copy rebuilt from a damaged file "
        "(`/work/shared/models/README.md`). Holes, thin parts and decimation change how often "
        "a cluster folds over itself.\n"
        "* **Clustering.** Our hierarchy follows MixKit's costs with a correct eigen-solver "
        f"(weights fit {config.hierarchy.fit:g}, orientation {config.hierarchy.orientation:g}, "
        f"shape {config.hierarchy.shape:g}); the original's Jacobi bug changes merge orders, "
        "hence which clusters exist.\n"
        "* **Counting.** The thesis does not say whether leaves are counted or how avg. max is "
        "averaged; both readings are given above (all nodes halves the internal rate).\n"
        "* **Estimator.** The centroid estimator counts a partly hidden face as wholly hidden; "
        "the diagnosis below re-measures the largest exceptions with a converging estimator."
    )
    diag = (
        pd.concat([d for d in diags if not d.empty], ignore_index=True)
        if any(not d.empty for d in diags)
        else pd.DataFrame()
    )
    rep.heading("Winding-number diagnosis of the largest exceptions")
    if diag.empty:
        rep.text("No exceptions to diagnose.")
    else:
        rep.csv(diag, "diagnosis")
        g = diag.groupby("model")
        frac = pd.DataFrame(
            {
                "diagnosed": g.size(),
                "w ≥ 2 (%)": 100 * g["has_w_ge_2"].mean(),
                f"gone with K={p.converge_samples} (%)": 100 * g["disappears"].mean(),
                "neither (%)": 100
                * g.apply(
                    lambda x: (~x["has_w_ge_2"] & ~x["disappears"]).mean(), include_groups=False
                ),
                "median Δx": g["dx"].median(),
                "median Δx converged": g["dx_converged"].median(),
            }
        ).reset_index()
        rep.table(
            frac,
            f"The {p.diagnose} largest exceptions per model (clusters ≥ "
            f"{p.min_faces} faces, each at its worst direction)",
            csv="diagnosis_summary",
        )
        neither = float((~diag["has_w_ge_2"] & ~diag["disappears"]).mean())
        rep.claim(
            "“The lower bound may only be violated when a cluster's projected boundary has "
            "regions with a winding number greater than one.” (§4.3.3, Eq. 51)",
            f"{100 * diag['has_w_ge_2'].mean():.1f} % of diagnosed exceptions have a w ≥ 2 "
            f"region; {100 * diag['disappears'].mean():.1f} % vanish with the converging "
            f"estimator; {100 * neither:.1f} % neither",
            "reproduced (every exception is explained)"
            if neither == 0
            else f"differs ({100 * neither:.1f} % unexplained: estimator noise beyond K="
            f"{p.converge_samples} or boundary-winding edge cases)",
        )
    if ffs:
        ff = pd.concat(ffs, ignore_index=True)
        rep.heading("Internal form factor bounds (Eqs. 69, 72)")
        summ = summarize_form_factors(ff)
        rep.csv(summ, "formfactor_by_depth")
        per = (
            ff[ff["A"] > 0]
            .groupby("model")
            .agg(
                clusters=("cluster", "size"),
                outside_pct=("outside", "mean"),
                above_pct=("above", "mean"),
                below_pct=("below", "mean"),
                width_mean=("width", "mean"),
                F_int_mean=("F_int", "mean"),
            )
            .reset_index()
        )
        for c in ("outside_pct", "above_pct", "below_pct"):
            per[c] *= 100
        rep.table(
            per,
            f"F_int from {p.ff_directions} directions (centroid VPA) against its "
            f"bounds, tolerance {ff.attrs.get('tol', 4 / p.ff_directions):.3g}",
            csv="formfactor_summary",
        )
        rep.figure(
            plots.plot_ff_width_vs_depth(ff.assign(estimator="centroid")),
            "ff_width",
            "Internal form factor bound width (upper − lower) vs node depth.",
        )
    return rep.write()
