"""Table 4: SUPA/VPA bounds exceptions on the 100k statues, beside the thesis's numbers.

Per model: :func:`harness.pipeline.run_exceptions` (the streamed Table 4
statistics) with the centroid estimator, and optionally the stratified one on
a subset of models. Then the winding-number diagnosis
(:func:`harness.winding.diagnose_exceptions`) of every cluster with an
exception, at its worst direction: the exact areas of the regions of winding
≥ 2, the front-facing area covered by a back-facing sheet and the converged
VPA of the cluster alone, from which :func:`classify` says which mechanism
accounts for the excess at each threshold. The internal form factor bounds
(:func:`harness.formfactor.internal_form_factors`) use the per-cluster VPA and
SUPA sums of the same pass.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments import common
from harness import plots, select
from harness.config import Config, VpaConfig, register_experiment
from harness.errors import HarnessError
from harness.formfactor import internal_form_factors, summarize_form_factors
from harness.mesh import Mesh
from harness.pipeline import run_exceptions, table4_frame
from harness.report import verdict
from harness.stats import threshold_label
from harness.tree import ClusterTree
from harness.winding import BATCH_FLOATS, BATCH_INTS, diagnose_exceptions

#: The thesis's Table 4 (percentages at Δx > 0, 0.001, 0.01; avg. max; largest max ≥ 16 faces).
THESIS = {
    "happy_buddha_100k": ("Buddha", (0.52, 0.44, 0.20), 0.0043, 0.066),
    "dragon_100k": ("Dragon", (0.38, 0.32, 0.14), 0.0034, 0.087),
    "isis_94k": ("Isis", (0.24, 0.18, 0.05), 0.0015, 0.068),
}

log = logging.getLogger(__name__)

#: Classes of :func:`classify`, in the order they are tried.
CLASSES = ("w_ge_2", "covered", "artifact", "neither")


@dataclass(frozen=True)
class Table4Params:
    """Extra estimators, diagnosis and form-factor settings.

    ``stratified_models`` also run with ``[vpa] estimator = "stratified"`` and
    ``stratified_samples`` per face. The winding diagnosis runs on every
    cluster with an exception at the smallest threshold, at its worst
    direction, with the VPA of the cluster alone re-estimated from
    ``converge_samples`` points per face (``converge_samples_small`` on
    clusters of fewer than ``min_faces`` faces, which are cheap and noisier;
    both square numbers); ``converge_tol`` (a fraction of the cluster's area)
    is that estimate's resolution, see :func:`classify`. On ``crosscheck``
    random pairs per model (seeded by ``crosscheck_seed``) the converged VPA is
    compared with the ray engine's stratified one (``crosscheck_samples`` per
    face), see :func:`crosscheck_vpa`. ``form_factors`` adds the internal form
    factor bounds from the main pass's sums. ``pair_census_models`` are also
    diagnosed at every exception pair (cluster, direction), not only at each
    cluster's worst direction (:func:`exception_pairs`), or at a uniform random
    sample of ``pair_sample`` of them (seeded by ``crosscheck_seed``; 0 = all).
    """

    stratified_models: tuple[str, ...] = ()
    pair_census_models: tuple[str, ...] = ()
    pair_sample: int = 0
    stratified_samples: int = 4
    min_faces: int = 16
    converge_samples: int = 16
    converge_samples_small: int = 64
    converge_tol: float = 0.002
    crosscheck: int = 200
    crosscheck_samples: int = 64
    crosscheck_seed: int = 0
    form_factors: bool = True
    rel_tol: float = 0.25


def _side(samples: int) -> int:
    n = math.isqrt(max(samples, 0))
    if samples < 1 or n * n != samples:
        raise HarnessError(f"table4: converge samples must be a square number >= 1, got {samples}")
    return n


def diagnose_pairs(
    mesh: Mesh,
    tree: ClusterTree,
    pairs: pd.DataFrame,
    dirs: np.ndarray,
    converge_samples: int = 16,
    converge_samples_small: int = 64,
    min_faces: int = 16,
) -> pd.DataFrame:
    """:func:`~harness.winding.diagnose_exceptions` of each pair, sampled per cluster size.

    Pairs (``cluster``, ``direction``, ``faces``) of clusters with at least
    ``min_faces`` faces use ``converge_samples`` points per face, smaller
    ones ``converge_samples_small``; ``vpa_layers`` is then the converged VPA
    of the cluster alone. Rows come back in the order of ``pairs``.
    """
    big = pairs["faces"].to_numpy() >= min_faces
    parts = [
        diagnose_exceptions(mesh, tree, pairs[mask], dirs, samples=_side(k))
        for mask, k in ((big, converge_samples), (~big, converge_samples_small))
    ]
    return pd.concat(parts).loc[pairs.index]


def classify(diag: pd.DataFrame, thresholds: tuple[float, ...], tol: float) -> pd.DataFrame:
    """Which mechanism accounts for each diagnosed exception, per threshold.

    With ``e = (SUPA − VPA_conv)`` the excess left under the converged VPA
    (``vpa_layers``) and ``A`` the cluster's area, ``S·ω − VPA ≤
    Σ_{w≥2}(w − 1)α + covered`` (:mod:`harness.winding`) says what geometry can
    produce it. For a pair with an exception at threshold t (``exc_gt_<t>``,
    the centroid estimator's Δx > t):

    * ``artifact``: ``e/A ≤ t + tol`` — under the converged VPA the pair is no
      exception at this threshold (within the estimate's resolution ``tol``);
    * ``w_ge_2``: else, if ``Σ_{w≥2}(w − 1)α ≥ e − tol·A`` — the thesis's
      regions alone are large enough to account for the excess;
    * ``covered``: else, if ``Σ_{w≥2}(w − 1)α + covered ≥ e − tol·A`` — it takes
      the front-facing w ≥ 1 area under a back-facing sheet as well;
    * ``neither``: else.

    Returns
    -------
    DataFrame
        ``diag`` with ``excess_converged`` (e), ``dx_converged`` (e/A) and
        ``class_gt_<t>`` per threshold (empty where no exception).
    """
    supa = np.maximum(diag["s_dot_w"].to_numpy(), 0.0)
    area = diag["area"].to_numpy()
    e = supa - diag["vpa_layers"].to_numpy()
    over = diag["excess_w_ge_2"].to_numpy()
    cov = diag["covered_w_pos_area"].to_numpy()
    out = diag.assign(excess_converged=e, dx_converged=e / area)
    slack = e - tol * area
    for t in thresholds:
        cls = np.select(
            [e / area <= t + tol, over >= slack, over + cov >= slack],
            ["artifact", "w_ge_2", "covered"],
            "neither",
        )
        lab = threshold_label(t)
        out[f"class_gt_{lab}"] = np.where(diag[f"exc_gt_{lab}"], cls, "")
    return out


def _worst_pairs(m: common.Prepared, clusters: pd.DataFrame, thr) -> pd.DataFrame:
    """Each cluster with an exception at the smallest threshold, at its worst direction."""
    sub = clusters[clusters[f"n_exc_gt_{threshold_label(min(thr))}"].to_numpy() > 0]
    return pd.DataFrame(
        {
            "cluster": sub["cluster"].to_numpy(np.int64),
            "direction": sub["dx_argmax"].to_numpy(np.int64),
            "faces": sub["faces"].to_numpy(np.int64),
            "dx": sub["dx_max"].to_numpy(),
            "area": m.attrs.A[sub["cluster"].to_numpy(np.int64)],
            **{
                f"exc_gt_{t}": sub[f"n_exc_gt_{t}"].to_numpy() > 0
                for t in map(threshold_label, thr)
            },
        }
    )


def exception_pairs(
    mesh: Mesh, tree: ClusterTree, attrs, dirs: np.ndarray, config: Config
) -> pd.DataFrame:
    """Every (cluster, direction) pair with an exception at the smallest threshold.

    The centroid VPA (:func:`harness.vpa.vpa_blocks`) against the public SUPA, and Δx
    as :mod:`harness.stats` computes it, so these are exactly the pairs Table 4
    counts. Columns as :func:`diagnose_pairs` takes them (``exc_gt_<t>``: Δx > t + eps).
    """
    from harness.estimators import supa
    from harness.vpa import vpa_blocks

    thr, eps = config.stats.thresholds, config.stats.eps
    A = np.asarray(attrs.A, dtype=np.float64)
    parts = []
    for sl, vpa, _, _ in vpa_blocks(
        mesh, tree, dirs, threads=config.vpa.threads, block=config.stats.block
    ):
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = np.where(A[:, None] > 0, (supa(attrs, dirs[sl]) - vpa) / A[:, None], 0.0)
        c, j = np.nonzero(dx > min(thr) + eps)
        parts.append((c, j + sl.start, dx[c, j]))
    c, j, x = (np.concatenate([q[i] for q in parts]) for i in range(3))
    return pd.DataFrame(
        {
            "cluster": c.astype(np.int64),
            "direction": j.astype(np.int64),
            "faces": tree.sizes[c],
            "dx": x,
            "area": A[c],
            **{f"exc_gt_{threshold_label(t)}": x > t + eps for t in thr},
        }
    )


def _diagnose(m: common.Prepared, pairs: pd.DataFrame, dirs, p: Table4Params, config: Config):
    """Diagnose and classify ``pairs`` (one model), refining the unexplained ones once."""
    thr = config.stats.thresholds
    diag = diagnose_pairs(
        m.mesh, m.tree, pairs, dirs, p.converge_samples, p.converge_samples_small, p.min_faces
    )
    diag = classify(diag, thr, p.converge_tol)
    # Re-estimate with 16x the points the pairs whose excess no mechanism accounts for
    # (a sampled VPA a little low is the only way the bound's inequality can fail).
    redo = (diag.filter(like="class_gt_") == "neither").any(axis=1).to_numpy()
    diag["refined"] = redo
    if redo.any():
        fine = diagnose_pairs(
            m.mesh, m.tree, pairs[redo], dirs, 16 * p.converge_samples,
            16 * p.converge_samples_small, p.min_faces,
        )  # fmt: skip
        cols = [*BATCH_FLOATS, *BATCH_INTS]
        diag.loc[redo, cols] = fine[cols].to_numpy()
        diag = classify(diag, thr, p.converge_tol)
    log.info("%s: %d exception pairs diagnosed, %d refined", m.spec, len(diag), redo.sum())
    diag.insert(0, "model", m.spec)
    return diag


def crosscheck_vpa(
    mesh: Mesh,
    tree: ClusterTree,
    diag: pd.DataFrame,
    dirs: np.ndarray,
    n: int,
    samples: int,
    thresholds: tuple[float, ...],
    tol: float,
    rng: np.random.Generator | int,
) -> pd.DataFrame:
    """The converged VPA of ``n`` random diagnosed pairs against the ray engine's.

    ``vpa_rays`` is :func:`harness.select.cluster_vpa` (stratified, ``samples``
    per face, seed 0) of the cluster alone, an independent estimate of the same
    VPA (rays through embree instead of 2D layers). Returns the chosen rows of
    ``diag`` (``classify``-ed) with ``vpa_rays``, ``diff`` = (vpa_rays −
    vpa_layers)/A and ``same_class`` (at the largest threshold, classifying
    with ``vpa_rays`` instead).
    """
    rng = np.random.default_rng(rng)
    pick = np.sort(rng.choice(len(diag), min(n, len(diag)), replace=False))
    sub = diag.iloc[pick]
    rays = [
        select.cluster_vpa(mesh, tree.faces_of(int(c)), dirs[[k]], "stratified", samples)[0]
        for c, k in zip(sub["cluster"], sub["direction"], strict=True)
    ]
    alt = classify(sub.assign(vpa_layers=rays), thresholds, tol)
    col = f"class_gt_{threshold_label(max(thresholds))}"
    return sub.assign(
        vpa_rays=rays,
        diff=(np.asarray(rays) - sub["vpa_layers"]) / sub["area"],
        same_class=alt[col] == sub[col],
    )


def diagnosis_fractions(
    diag: pd.DataFrame, thresholds: tuple[float, ...], min_faces: int = 16
) -> pd.DataFrame:
    """Per model, threshold and size: the share of exception clusters in each class.

    Classes are those of :func:`classify`; rows for all clusters (``size`` =
    ``all``) and for those of at least ``min_faces`` faces. Also, for comparison
    with the thesis's rule read as presence only, the share with any region of
    w ≥ 2 (``w_ge_2_present``), and magnitudes: the medians of Δx, of the
    converged Δx and of the two mechanisms' areas over the cluster's area.
    """
    rows = []
    for model, g in diag.groupby("model", sort=False):
        for t in thresholds:
            lab = threshold_label(t)
            for size, part in (("all", g), (f">={min_faces}", g[g["faces"] >= min_faces])):
                sub = part[part[f"class_gt_{lab}"] != ""]
                if sub.empty:
                    continue
                cls = sub[f"class_gt_{lab}"]
                rows.append(
                    {
                        "model": model,
                        "threshold": t,
                        "size": size,
                        "clusters": len(sub),
                        **{c: 100 * float((cls == c).mean()) for c in CLASSES},
                        "w_ge_2_present": 100 * float(sub["has_w_ge_2"].mean()),
                        "median_dx": sub["dx"].median(),
                        "median_dx_converged": sub["dx_converged"].median(),
                        "median_excess_w_ge_2": (sub["excess_w_ge_2"] / sub["area"]).median(),
                        "median_covered": (sub["covered_w_pos_area"] / sub["area"]).median(),
                    }
                )
    return pd.DataFrame(rows)


@register_experiment("table4", Table4Params)
def run(config: Config) -> Path:
    p: Table4Params = config.params
    _side(p.converge_samples), _side(p.converge_samples_small)  # fail before the long pass
    if not p.converge_tol >= 0:
        raise HarnessError(f"table4: converge_tol must be >= 0, got {p.converge_tol}")
    if p.crosscheck < 0:
        raise HarnessError(f"table4: crosscheck must be >= 0, got {p.crosscheck}")
    if p.pair_sample < 0:
        raise HarnessError(f"table4: pair_sample must be >= 0, got {p.pair_sample}")
    for key in ("stratified_models", "pair_census_models"):
        extra = sorted(set(getattr(p, key)) - set(config.models))
        if extra:
            raise HarnessError(f"table4: {key} lists {', '.join(extra)}, not among the models")
    rep = common.start(config, "Table 4: SUPA as a lower bound on the VPA")
    dirs = common.directions(config)
    thr = config.stats.thresholds
    labels = [threshold_label(t) for t in thr]
    strat_cfg = dataclasses.replace(
        config,
        vpa=VpaConfig("stratified", p.stratified_samples, config.vpa.seed, config.vpa.threads),
    )
    skipped: list[str] = []
    summaries, cluster_frames, diags, checks, ffs, done = [], [], [], [], [], []
    pair_diags, pair_counts = [], []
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
        diags.append(_diagnose(m, _worst_pairs(m, clusters, thr), dirs, p, config))
        if m.spec in p.pair_census_models:
            pairs = exception_pairs(m.mesh, m.tree, m.attrs, dirs, config)
            total = len(pairs)
            if 0 < p.pair_sample < total:
                rng = np.random.default_rng(p.crosscheck_seed)
                pairs = pairs.iloc[np.sort(rng.choice(len(pairs), p.pair_sample, replace=False))]
            pair_counts.append((m.spec, total, len(pairs)))
            pair_diags.append(_diagnose(m, pairs.reset_index(drop=True), dirs, p, config))
        if p.crosscheck:
            checks.append(
                crosscheck_vpa(
                    m.mesh, m.tree, diags[-1], dirs, p.crosscheck, p.crosscheck_samples, thr,
                    p.converge_tol, p.crosscheck_seed,
                )
            )  # fmt: skip
        if p.form_factors:
            a = m.attrs
            ff = internal_form_factors(
                a.A, a.S, a.nupa_obb, clusters["vpa_sum"].to_numpy(), len(dirs), a.side_areas,
                clusters["supa_sum"].to_numpy(),
            )  # fmt: skip
            ff["depth"] = m.tree.depth
            ff["n_faces"] = m.tree.sizes
            ff["model"] = m.spec
            ffs.append(ff)
        done.append(m)
    if not common.skipped_note(rep, skipped, bool(summaries)):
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
        "the diagnosis below re-measures the exceptions with a converging estimator."
    )
    diag = pd.concat(diags, ignore_index=True)
    rep.heading("Winding-number diagnosis of the exceptions")
    if diag.empty:
        rep.text("No exceptions to diagnose.")
    else:
        rep.csv(diag, "diagnosis")
        frac = diagnosis_fractions(diag, thr, p.min_faces)
        rep.text(
            f"Scope: every cluster with an exception (Δx > {labels[0]}), at its worst direction "
            "(the direction of its Δx_max); a cluster counts at threshold t when its Δx_max > t. "
            "Per pair: the exact areas α of the projected boundary's regions of each winding "
            "number w (Eq. 51), and, from sample points on every face "
            f"({p.converge_samples} per face on clusters of ≥ {p.min_faces} faces, "
            f"{p.converge_samples_small} on smaller ones), the area where w ≥ 1 but the "
            "nearest layer is back-facing (`covered`) and the VPA of the cluster alone "
            "(converged; the excess left is e = SUPA − VPA). Since S·ω − VPA ≤ "
            "Σ_{w≥2}(w−1)α + covered, a class is given only when the mechanism's area "
            "accounts for e, within the converged estimate's resolution "
            f"{p.converge_tol:g}·A: `artifact` e/A ≤ t + {p.converge_tol:g} (the exception "
            "goes with the converged VPA); else `w_ge_2` Σ_{w≥2}(w−1)α ≥ e − tol·A; else "
            "`covered` (adding the covered area) ≥ e − tol·A; else `neither`. "
            "Pairs left `neither` are re-estimated once with 16× the points per face "
            "(`refined`) and classified again. `w_ge_2_present` is the share with any region "
            "of w ≥ 2 (the rule read as presence only)."
        )
        rep.table(
            frac.rename(
                columns={
                    "w_ge_2": "w ≥ 2 (%)",
                    "covered": "covered (%)",
                    "artifact": "artifact (%)",
                    "neither": "neither (%)",
                    "w_ge_2_present": "w ≥ 2 present (%)",
                    "median_dx": "median Δx",
                    "median_dx_converged": "median Δx converged",
                    "median_excess_w_ge_2": "median Σ(w−1)α/A",
                    "median_covered": "median covered/A",
                }
            ),
            "Exception clusters per model, threshold and size (all, or ≥ min_faces faces), by "
            "the mechanism that accounts for them",
            csv="diagnosis_summary",
        )
        top = frac[(frac["threshold"] == max(thr)) & (frac["size"] == "all")]
        n = top["clusters"].to_numpy(float)
        pct = {c: float((n * top[c]).sum() / n.sum()) for c in (*CLASSES, "w_ge_2_present")}
        rep.claim(
            "“The lower bound may only be violated when a cluster's projected boundary has "
            "regions with a winding number greater than one.” (§4.3.3, Eq. 51)",
            f"over all {int(n.sum())} clusters with Δx > {labels[-1]} (all models): "
            f"{pct['w_ge_2']:.1f} % accounted for by w ≥ 2 regions, {pct['covered']:.1f} % need "
            f"a front region under a back-facing sheet, {pct['artifact']:.1f} % go with the "
            f"converged VPA, {pct['neither']:.1f} % neither ({pct['w_ge_2_present']:.1f} % have "
            "some w ≥ 2 region)",
            "differs: w ≥ 2 is not necessary (a covered front region also violates the bound)"
            if pct["covered"] > 0
            else "reproduced",
        )
    if pair_diags:
        every = pd.concat(pair_diags, ignore_index=True)
        frac = diagnosis_fractions(every, thr, p.min_faces).rename(columns={"clusters": "pairs"})
        rep.table(
            frac[["model", "threshold", "size", "pairs", *CLASSES, "w_ge_2_present"]],
            "Exception pairs (cluster, direction) of "
            + ", ".join(f"{name} ({n} of {total} diagnosed)" for name, total, n in pair_counts)
            + ", not only each cluster's worst direction (a seeded uniform sample where not "
            "all): the same diagnosis and classes (%)",
            csv="diagnosis_pairs_summary",
        )
    if checks:
        chk = pd.concat(checks, ignore_index=True)
        rep.csv(chk, "diagnosis_crosscheck")
        per = (
            chk.groupby("model", sort=False)
            .agg(
                pairs=("diff", "size"),
                median_diff=("diff", "median"),
                median_abs_diff=("diff", lambda x: x.abs().median()),
                p95_abs_diff=("diff", lambda x: x.abs().quantile(0.95)),
                same_class_pct=("same_class", "mean"),
            )
            .reset_index()
        )
        per["same_class_pct"] *= 100
        rep.table(
            per,
            f"Converged VPA (2D layers) against the ray engine's stratified VPA "
            f"(K={p.crosscheck_samples}) on {p.crosscheck} random diagnosed pairs per model: "
            f"(rays − layers)/A, and the share whose class at Δx > {labels[-1]} is the same "
            "with either",
            csv="diagnosis_crosscheck_summary",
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
            f"F_int from the main pass's {len(dirs)} directions ({config.vpa.estimator} "
            f"VPA, per-cluster Σ_k VPA(ω_k)) against its bounds, tolerance "
            f"{ff.attrs['tol']:.3g}",
            csv="formfactor_summary",
        )
        rep.figure(
            plots.plot_ff_width_vs_depth(ff.assign(estimator=config.vpa.estimator)),
            "ff_width",
            "Internal form factor bound width (upper − lower) vs node depth.",
        )
    return rep.write()
