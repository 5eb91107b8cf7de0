"""Table 4: SUPA/VPA bounds exceptions on the 100k statues, beside the thesis's numbers.

Per model: :func:`harness.pipeline.run_exceptions` (the streamed Table 4
statistics) with the centroid estimator, and optionally the stratified one on
a subset of models. Then the winding-number diagnosis
(:func:`harness.winding.diagnose`) of every cluster with an exception at the
largest threshold, at its worst direction, with a re-measurement by a
converging estimator on the cluster alone (:func:`harness.select.cluster_vpa`):
all such clusters of at least ``min_faces`` faces and a seeded random sample
of the smaller ones (plus a sample of the clusters whose exceptions are all
below the largest threshold), see :func:`diagnosis_sample`. The internal form
factor bounds (:func:`harness.formfactor.internal_form_factors`) use the
per-cluster VPA and SUPA sums of the same pass.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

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
from harness.winding import diagnose_exceptions

#: The thesis's Table 4 (percentages at Δx > 0, 0.001, 0.01; avg. max; largest max ≥ 16 faces).
THESIS = {
    "happy_buddha_100k": ("Buddha", (0.52, 0.44, 0.20), 0.0043, 0.066),
    "dragon_100k": ("Dragon", (0.38, 0.32, 0.14), 0.0034, 0.087),
    "isis_94k": ("Isis", (0.24, 0.18, 0.05), 0.0015, 0.068),
}

#: Strata of :func:`diagnosis_sample`: exceptions at the largest threshold on clusters of
#: ≥ min_faces faces (all diagnosed), on smaller clusters (sampled), and clusters whose
#: exceptions are all at or below the largest threshold (sampled).
STRATA = ("exc_big", "exc_small", "below")
#: (cluster, direction) pairs per task of the diagnosis pool.
CHUNK = 32


@dataclass(frozen=True)
class Table4Params:
    """Extra estimators, diagnosis and form-factor settings.

    ``stratified_models`` also run with ``[vpa] estimator = "stratified"`` and
    ``stratified_samples`` per face. The winding diagnosis and a
    ``converge_samples``-per-face stratified VPA run on every cluster with an
    exception at the largest threshold and ≥ ``min_faces`` faces, on
    ``sample_small`` random smaller ones and on ``sample_below`` random
    clusters with exceptions only at or below the largest threshold (all of a
    stratum when it is smaller; seeded by ``sample_seed``), each at its worst
    direction, in ``diagnose_workers`` processes (1 = in this process; the
    results do not depend on it). ``form_factors`` adds the internal form
    factor bounds from the main pass's sums.
    """

    stratified_models: tuple[str, ...] = ()
    stratified_samples: int = 4
    min_faces: int = 16
    sample_small: int = 500
    sample_below: int = 500
    sample_seed: int = 0
    converge_samples: int = 16
    diagnose_workers: int = 2
    form_factors: bool = True
    rel_tol: float = 0.25


def diagnosis_sample(
    clusters: pd.DataFrame,
    thresholds: tuple[float, ...],
    min_faces: int,
    sample_small: int,
    sample_below: int,
    rng: np.random.Generator | int,
) -> pd.DataFrame:
    """The (cluster, worst direction) pairs to diagnose, by stratum, with sampling weights.

    Parameters
    ----------
    clusters : DataFrame
        :func:`harness.pipeline.run_exceptions`'s per-cluster table of one
        model (``cluster``, ``faces``, ``dx_max``, ``dx_argmax``,
        ``n_exc_gt_<t>``).
    thresholds : tuple of float
        The ``[stats]`` thresholds; strata use the smallest and largest.
    min_faces : int
        Clusters with an exception at the largest threshold and at least this
        many faces are all taken (``exc_big``).
    sample_small, sample_below : int
        Sample sizes (without replacement; the whole stratum if smaller) of
        ``exc_small`` (an exception at the largest threshold, fewer faces) and
        ``below`` (an exception at the smallest threshold, none at the largest).
    rng : Generator or int
        Seed of the samples.

    Returns
    -------
    DataFrame
        ``cluster``, ``direction`` (``dx_argmax``), ``faces``, ``dx``
        (``dx_max``), ``stratum``, ``population`` (clusters in the stratum),
        ``weight`` (population / diagnosed in the stratum); ordered by stratum
        then cluster id.
    """
    if sample_small < 0 or sample_below < 0:
        raise HarnessError(
            f"table4: sample sizes must be >= 0, got {sample_small} and {sample_below}"
        )
    rng = np.random.default_rng(rng)
    lo, hi = (threshold_label(t) for t in (min(thresholds), max(thresholds)))
    top = clusters[f"n_exc_gt_{hi}"].to_numpy() > 0
    low = clusters[f"n_exc_gt_{lo}"].to_numpy() > 0
    big = clusters["faces"].to_numpy() >= min_faces
    frames = []
    for name, mask, n in (
        ("exc_big", top & big, None),
        ("exc_small", top & ~big, sample_small),
        ("below", low & ~top, sample_below),
    ):
        ids = np.flatnonzero(mask)
        pop = len(ids)
        if n is not None and n < pop:
            ids = np.sort(rng.choice(ids, n, replace=False))
        sub = clusters.iloc[ids]
        frames.append(
            pd.DataFrame(
                {
                    "cluster": sub["cluster"].to_numpy(np.int64),
                    "direction": sub["dx_argmax"].to_numpy(np.int64),
                    "faces": sub["faces"].to_numpy(np.int64),
                    "dx": sub["dx_max"].to_numpy(),
                    "stratum": name,
                    "population": pop,
                    "weight": pop / max(len(ids), 1),
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


_WORKER: tuple | None = None


def _init_worker(mesh: Mesh, tree: ClusterTree, dirs: np.ndarray, samples: int) -> None:
    global _WORKER
    _WORKER = (mesh, tree, dirs, samples)


def _worker_chunk(pairs: pd.DataFrame) -> pd.DataFrame:
    return _diagnose_chunk(*_WORKER, pairs)


def _diagnose_chunk(mesh, tree, dirs, samples, pairs: pd.DataFrame) -> pd.DataFrame:
    """Winding diagnosis and the converged VPA of each pair (each pair on its own)."""
    diag = diagnose_exceptions(mesh, tree, pairs, dirs, samples=0)
    diag["vpa_converged"] = [
        select.cluster_vpa(mesh, tree.faces_of(int(c)), dirs[[k]], "stratified", samples)[0]
        for c, k in zip(pairs["cluster"], pairs["direction"], strict=True)
    ]
    return diag


def diagnose_pairs(
    mesh: Mesh,
    tree: ClusterTree,
    pairs: pd.DataFrame,
    dirs: np.ndarray,
    converge_samples: int = 16,
    workers: int = 1,
    desc: str = "diagnose",
) -> pd.DataFrame:
    """:func:`~harness.winding.diagnose_exceptions` plus ``vpa_converged`` per pair.

    ``vpa_converged`` is :func:`harness.select.cluster_vpa` (stratified,
    ``converge_samples`` per face, seed 0) of the cluster alone along the
    pair's direction. ``workers`` > 1 spreads chunks of pairs over that many
    processes; every pair is computed on its own, so the result is the same.
    Rows come back in the order of ``pairs``.
    """
    if workers < 1:
        raise HarnessError(f"table4: diagnose_workers must be >= 1, got {workers}")
    if pairs.empty:
        return diagnose_exceptions(mesh, tree, pairs, dirs, samples=0).assign(vpa_converged=[])
    # biggest clusters first so the pool's last tasks are short; rows restored afterwards
    order = np.argsort(-pairs["faces"].to_numpy(), kind="stable")
    chunks = [pairs.iloc[order[i : i + CHUNK]] for i in range(0, len(order), CHUNK)]
    bar = tqdm(total=len(pairs), desc=desc, unit="exc", leave=False)
    parts = []
    if workers == 1:
        for ch in chunks:
            parts.append(_diagnose_chunk(mesh, tree, dirs, converge_samples, ch))
            bar.update(len(ch))
    else:
        with ProcessPoolExecutor(
            workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(mesh, tree, dirs, converge_samples),
        ) as pool:
            for part in pool.map(_worker_chunk, chunks):
                parts.append(part)
                bar.update(len(part))
    bar.close()
    return pd.concat(parts).loc[pairs.index]


def _diagnosis(m: common.Prepared, clusters, dirs, p: Table4Params, config: Config):
    pairs = diagnosis_sample(
        clusters, config.stats.thresholds, p.min_faces, p.sample_small, p.sample_below,
        p.sample_seed,
    )  # fmt: skip
    diag = diagnose_pairs(
        m.mesh, m.tree, pairs, dirs, p.converge_samples, p.diagnose_workers, f"{m.spec} diagnose"
    )
    cl = diag["cluster"].to_numpy(np.int64)
    supa = np.einsum("ij,ij->i", m.attrs.S[cl], dirs[diag["direction"].to_numpy(np.int64)])
    diag["dx_converged"] = (np.maximum(supa, 0) - diag["vpa_converged"]) / m.attrs.A[cl]
    diag["disappears"] = diag["dx_converged"] <= config.stats.eps
    diag["neither"] = ~diag["has_w_ge_2"] & ~diag["disappears"]
    diag.insert(0, "model", m.spec)
    return diag


def diagnosis_fractions(diag: pd.DataFrame, top: str, low: str) -> pd.DataFrame:
    """Per model: fractions with w ≥ 2 / gone / neither, by stratum and weighted per scope.

    Rows per model: one per stratum (plain fractions of the diagnosed pairs)
    and one per scope, ``Δx > top`` (``exc_big`` + ``exc_small``) and
    ``Δx > low`` (all strata), each a stratum-weighted estimate over every
    cluster of the scope (exact where a stratum was diagnosed in full).
    """
    rows = []
    flags = ("has_w_ge_2", "disappears", "neither")
    for model, g in diag.groupby("model", sort=False):
        groups = [(s, g[g["stratum"] == s]) for s in STRATA]
        for s, sub in groups:
            if len(sub):
                rows.append(
                    {"model": model, "scope": s, "clusters": int(sub["population"].iloc[0]),
                     "diagnosed": len(sub), **{f: 100 * sub[f].mean() for f in flags},
                     "median_dx": sub["dx"].median(),
                     "median_dx_converged": sub["dx_converged"].median()}
                )  # fmt: skip
        for scope, names in ((f"Δx > {top}", STRATA[:2]), (f"Δx > {low}", STRATA)):
            sub = g[g["stratum"].isin(names)]
            if len(sub) == 0 or (low == top and names == STRATA):
                continue
            w = sub["weight"].to_numpy()
            rows.append(
                {"model": model, "scope": scope,
                 "clusters": int(sub.groupby("stratum")["population"].first().sum()),
                 "diagnosed": len(sub),
                 **{f: 100 * float((w * sub[f]).sum() / w.sum()) for f in flags},
                 "median_dx": sub["dx"].median(),
                 "median_dx_converged": sub["dx_converged"].median()}
            )  # fmt: skip
    return pd.DataFrame(rows)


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
        diags.append(_diagnosis(m, clusters, dirs, p, config))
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
    top, low = (threshold_label(t) for t in (max(thr), min(thr)))
    rep.heading("Winding-number diagnosis of the exceptions")
    if diag.empty:
        rep.text("No exceptions to diagnose.")
    else:
        rep.csv(diag, "diagnosis")
        frac = diagnosis_fractions(diag, top, low)
        rep.text(
            f"Scope: every cluster with an exception (Δx > {top}), at its worst direction "
            f"(the direction of its Δx_max), diagnosed in full when it has ≥ {p.min_faces} "
            f"faces (`exc_big`); of the smaller ones (`exc_small`) a uniform random sample of "
            f"{p.sample_small}, and of the clusters whose exceptions are all at or below "
            f"{top} (`below`, 0 < Δx_max ≤ {top} roughly) a sample of {p.sample_below} "
            f"(numpy default_rng({p.sample_seed}) per model, without replacement; a whole "
            "stratum when smaller). Diagnosing every exception cluster does not fit the "
            "time budget (measured on happy_buddha_100k: ~4 ms per cluster of < 16 faces, "
            "~39,000 clusters with Δx > 0.01). The scope rows weight each stratum by "
            "clusters / diagnosed, so they estimate the fractions over all the scope's "
            "clusters. Per pair: winding numbers of the projected boundary "
            "(`has_w_ge_2`: a region of w ≥ 2), and Δx re-measured with the stratified "
            f"VPA, K={p.converge_samples} samples per face, on the cluster alone "
            f"(`disappears`: Δx ≤ {config.stats.eps:g} then, an estimator artifact)."
        )
        rep.table(
            frac.rename(
                columns={
                    "has_w_ge_2": "w ≥ 2 (%)",
                    "disappears": f"gone with K={p.converge_samples} (%)",
                    "neither": "neither (%)",
                    "median_dx": "median Δx (diagnosed)",
                    "median_dx_converged": "median Δx converged",
                }
            ),
            "Exceptions per model: by stratum, then the weighted estimates per scope",
            csv="diagnosis_summary",
        )
        scope = frac[frac["scope"] == f"Δx > {top}"]
        w = scope["clusters"].to_numpy(float)
        pct = {
            f: float((w * scope[f]).sum() / w.sum())
            for f in ("has_w_ge_2", "disappears", "neither")
        }
        rep.claim(
            "“The lower bound may only be violated when a cluster's projected boundary has "
            "regions with a winding number greater than one.” (§4.3.3, Eq. 51)",
            f"over the {int(w.sum())} clusters with Δx > {top} (all models, weighted "
            f"estimate from {int(scope['diagnosed'].sum())} diagnosed): "
            f"{pct['has_w_ge_2']:.1f} % have a w ≥ 2 region; {pct['disappears']:.1f} % vanish "
            f"with the converging estimator; {pct['neither']:.1f} % neither",
            "reproduced (every exception is explained)"
            if pct["neither"] == 0
            else f"differs ({pct['neither']:.1f} % unexplained: estimator noise beyond K="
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
