"""Table 4: SUPA/VPA bounds exceptions on the 100k statues, beside the thesis's numbers.

Per model: :func:`harness.pipeline.run_exceptions` (the streamed Table 4
statistics) with the centroid estimator, and optionally the stratified one on
a subset of models. Then the census of the exceptions (:mod:`harness.census`):
every cluster with an exception is diagnosed at its worst direction and
classified by the mechanism that accounts for the excess at each threshold.
The internal form factor bounds use the per-cluster VPA and SUPA sums of the
same pass.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from experiments import common
from harness import census, plots
from harness.config import Config, VpaConfig, register_experiment
from harness.errors import HarnessError
from harness.formfactor import summarize_form_factors
from harness.pipeline import run_exceptions, table4_frame
from harness.report import verdict
from harness.stats import threshold_label


@dataclass(frozen=True)
class Table4Params:
    """Extra estimators, diagnosis and form-factor settings.

    ``stratified_models`` also run with ``[vpa] estimator = "stratified"`` and
    ``stratified_samples`` per face; ``exact_models`` with ``estimator = "exact"`` (the
    true VPA, :mod:`harness.exact`: their rows are the bound's true exception rates).
    The winding diagnosis runs on every
    cluster with an exception at the smallest threshold, at its worst
    direction. With ``exact_census`` (the default) it samples nothing: exact layer terms
    and the exact VPA of the cluster alone (:func:`harness.census.diagnose_and_classify`),
    classes without tolerance beyond float rounding. With ``exact_census = false`` the VPA
    of the cluster alone is re-estimated from ``converge_samples`` points per face
    (``converge_samples_small`` on clusters of fewer than ``min_faces`` faces, which are
    cheap and noisier; both square numbers) and ``converge_tol`` (a fraction of the
    cluster's area) is that estimate's resolution, see :func:`harness.census.classify`. On
    ``crosscheck`` random pairs per model (seeded by ``crosscheck_seed``) the census's VPA
    is compared with the ray engine's stratified one (``crosscheck_samples`` per face), see
    :func:`harness.census.crosscheck_vpa`. ``form_factors`` adds the internal form factor
    bounds from the main pass's sums. ``pair_census_models`` are also diagnosed at every
    exception pair (cluster, direction), not only at each cluster's worst direction
    (:func:`harness.census.exception_pairs`), or at a uniform random sample of
    ``pair_sample`` of them (seeded by ``crosscheck_seed``; 0 = all).
    ``pair_verdict_models`` have every exception pair judged violated or artifact by the
    exact VPA of every cluster and direction (:func:`harness.census.pair_verdicts`:
    no layers, so all pairs at the cost of one exact pass).
    """

    stratified_models: tuple[str, ...] = ()
    exact_models: tuple[str, ...] = ()
    pair_census_models: tuple[str, ...] = ()
    pair_sample: int = 0
    pair_verdict_models: tuple[str, ...] = ()
    stratified_samples: int = 4
    min_faces: int = 16
    converge_samples: int = 16
    converge_samples_small: int = 64
    converge_tol: float = 0.002
    crosscheck: int = 200
    crosscheck_samples: int = 64
    crosscheck_seed: int = 0
    form_factors: bool = True
    exact_census: bool = True
    rel_tol: float = 0.25

    @property
    def convergence(self) -> census.Convergence:
        """The diagnosis's sampling settings."""
        return census.Convergence(
            self.converge_samples, self.converge_samples_small, self.min_faces, self.converge_tol
        )


@dataclass
class _Measured:
    """What the per-model passes of :func:`run` collect, in model order."""

    summaries: list = dataclasses.field(default_factory=list)
    clusters: list = dataclasses.field(default_factory=list)
    diags: list = dataclasses.field(default_factory=list)
    checks: list = dataclasses.field(default_factory=list)
    ffs: list = dataclasses.field(default_factory=list)
    pair_diags: list = dataclasses.field(default_factory=list)
    pair_counts: list = dataclasses.field(default_factory=list)
    verdicts: list = dataclasses.field(default_factory=list)
    done: list = dataclasses.field(default_factory=list)


def _check(config: Config) -> None:
    """Reject bad ``[params]`` before the long pass."""
    p: Table4Params = config.params
    p.convergence.check()
    if p.crosscheck < 0:
        raise HarnessError(f"table4: crosscheck must be >= 0, got {p.crosscheck}")
    if p.pair_sample < 0:
        raise HarnessError(f"table4: pair_sample must be >= 0, got {p.pair_sample}")
    for key in ("stratified_models", "exact_models", "pair_census_models", "pair_verdict_models"):
        extra = sorted(set(getattr(p, key)) - set(config.models))
        if extra:
            raise HarnessError(f"table4: {key} lists {', '.join(extra)}, not among the models")


def _measure(m: common.Prepared, config: Config, dirs, acc: _Measured) -> None:
    """The Table 4 passes, the census and the form factors of one model, into ``acc``."""
    p: Table4Params = config.params
    thr = config.stats.thresholds
    conv = p.convergence
    s, clusters, _ = run_exceptions(m.mesh, config, tree=m.tree)
    s["model"] = m.spec
    acc.summaries.append(s)
    clusters["model"] = m.spec
    acc.clusters.append(clusters)
    if m.spec in p.stratified_models:
        strat = VpaConfig("stratified", p.stratified_samples, config.vpa.seed, config.vpa.threads)
        s2, _, _ = run_exceptions(m.mesh, dataclasses.replace(config, vpa=strat), tree=m.tree)
        s2["model"] = m.spec
        acc.summaries.append(s2)
    if m.spec in p.exact_models:
        exact = VpaConfig("exact", 1, config.vpa.seed, config.vpa.threads)
        s3, _, _ = run_exceptions(m.mesh, dataclasses.replace(config, vpa=exact), tree=m.tree)
        s3["model"] = m.spec
        acc.summaries.append(s3)
    worst = census.worst_pairs(clusters, m.attrs.A, thr)
    acc.diags.append(_census(m, worst, dirs, thr, conv, p.exact_census, config.vpa.threads))
    if m.spec in p.pair_census_models:
        pairs = census.exception_pairs(m.mesh, m.tree, m.attrs, dirs, config)
        total = len(pairs)
        pairs = census.sample_pairs(pairs, p.pair_sample, p.crosscheck_seed)
        acc.pair_counts.append((m.spec, total, len(pairs)))
        acc.pair_diags.append(
            _census(m, pairs.reset_index(drop=True), dirs, thr, conv, p.exact_census,
                    config.vpa.threads)
        )  # fmt: skip
    if m.spec in p.pair_verdict_models:
        verdict = census.pair_verdicts(m.mesh, m.tree, m.attrs, dirs, config)
        verdict.insert(0, "model", m.spec)
        acc.verdicts.append(verdict)
    if p.crosscheck:
        acc.checks.append(
            census.crosscheck_vpa(
                m.mesh, m.tree, acc.diags[-1], dirs, p.crosscheck, p.crosscheck_samples, thr,
                census.EXACT_ROUNDING if p.exact_census else p.converge_tol, p.crosscheck_seed,
            )
        )  # fmt: skip
    if p.form_factors:
        ff = census.cluster_form_factors(m.attrs, m.tree, clusters, len(dirs))
        ff["model"] = m.spec
        acc.ffs.append(ff)
    acc.done.append(m)


def _census(m: common.Prepared, pairs: pd.DataFrame, dirs, thr, conv, exact, threads):
    diag = census.diagnose_and_classify(m.mesh, m.tree, pairs, dirs, thr, conv, exact, threads)
    diag.insert(0, "model", m.spec)
    return diag


@register_experiment("table4", Table4Params)
def run(config: Config) -> Path:
    _check(config)
    rep = common.start(config, "Table 4: SUPA as a lower bound on the VPA")
    dirs = common.directions(config)
    skipped: list[str] = []
    acc = _Measured()
    for m in common.models(config, skipped, "table4"):
        _measure(m, config, dirs, acc)
    if not common.skipped_note(rep, skipped, bool(acc.summaries)):
        return rep.write()
    table = table4_frame(acc.summaries, config.stats.thresholds)
    rep.csv(table, "table4")
    rep.csv(pd.concat(acc.clusters, ignore_index=True), "clusters")
    _report_table4(rep, config, table, len(dirs), acc.done)
    _report_diagnosis(rep, config, acc)
    if acc.ffs:
        _report_form_factors(rep, config, pd.concat(acc.ffs, ignore_index=True), len(dirs))
    return rep.write()


def _report_table4(rep, config: Config, table: pd.DataFrame, n_dirs: int, done) -> None:
    """Table 4 beside the thesis's, its bars, the claims and why the numbers differ."""
    p: Table4Params = config.params
    labels = [threshold_label(t) for t in config.stats.thresholds]
    rep.text(
        f"{n_dirs} {config.directions.method} directions; every cluster; Δx = (SUPA − VPA)/A; "
        f"thresholds {', '.join(labels)} (an exception when Δx > t + {config.stats.eps:g}). "
        "VPA estimator `centroid` = the thesis's (one ray per face centre)"
        + (
            f"; `stratified` with {p.stratified_samples} samples per face on "
            + ", ".join(p.stratified_models)
            if p.stratified_models
            else ""
        )
        + (
            "; `exact` (the true VPA: exact visible regions, no sampling) on "
            + ", ".join(p.exact_models)
            if p.exact_models
            else ""
        )
        + ". “All nodes” counts every (cluster, direction) pair including single-face leaves "
        "(never exceptions); “internal” leaves them out. avg max (all) averages max(Δx_max, 0) "
        "over all clusters, (exc) over clusters with an exception at the first threshold.\n\n"
        + common.tree_note(done)
    )
    side = census.thesis_side_by_side(table, config.stats.thresholds, config.stats.min_faces)
    rep.table(
        side,
        "Table 4 side by side with the thesis (internal avg max = over clusters with an exception)",
        csv="table4_vs_thesis",
    )
    rep.figure(
        plots.plot_exception_rates(census.exception_rates(side, config.stats.thresholds)),
        "table4_bars",
        "Table 4 as bars: exception percentages, measured and the thesis's.",
    )
    big_col = f"max_ge{config.stats.min_faces}"
    for r in table[table["estimator"] == "centroid"].to_dict("records"):
        if r["model"] not in census.THESIS:
            continue
        name, pct, avg, big = census.THESIS[r["model"]]
        got = ", ".join(f"{r[f'pct_gt_{t}']:.2f}" for t in labels)
        gin = ", ".join(f"{r[f'pct_internal_gt_{t}']:.2f}" for t in labels)
        rep.claim(
            f"{name}: {pct[0]:.2f}% / {pct[1]:.2f}% / {pct[2]:.2f}% exceptions, avg. max "
            f"{avg}, largest max {big} (Table 4)",
            f"all nodes {got} %, internal {gin} %; avg max {r['avg_max_all']:.4f} (all) / "
            f"{r['avg_max_exc']:.4f} (exc); largest max {r[big_col]:.3f}",
            f"Δx>0 all nodes: {verdict(r['pct_gt_0'], pct[0], p.rel_tol, unit='%')}; "
            f"Δx>0.01: {verdict(r[f'pct_gt_{labels[-1]}'], pct[2], p.rel_tol, unit='%')}; "
            f"largest max: {verdict(r[big_col], big, p.rel_tol)}",
        )
    top01 = table[f"pct_gt_{labels[-1]}"].max()
    cap = census.THESIS_MAX_PCT
    rep.claim(
        f"“No model has more than {cap:g}% exceptions where Δx > {labels[-1]}.”",
        f"largest over models (all nodes): {top01:.3f} %",
        "reproduced" if top01 <= cap else f"differs ({top01:.3f} % > {cap:g} %)",
    )
    rep.heading("Why the numbers differ")
    h = config.hierarchy
    rep.text(
        "* **Models.** The thesis's Buddha and Dragon were Stanford scans simplified to 100,000 "
        "triangles by its author; ours are third-party 100k simplifications (tools not stated), "
        "and Isis is a 93,820-triangle copy rebuilt from a damaged file "
        "(`/work/shared/models/README.md`). Holes, thin parts and decimation change how often "
        "a cluster folds over itself.\n"
        "* **Clustering.** Our hierarchy follows MixKit's costs with a correct eigen-solver "
        f"(weights fit {h.fit:g}, orientation {h.orientation:g}, shape {h.shape:g}); the "
        "original's Jacobi bug changes merge orders, hence which clusters exist.\n"
        "* **Counting.** The thesis does not say whether leaves are counted or how avg. max is "
        "averaged; both readings are given above (all nodes halves the internal rate).\n"
        "* **Estimator.** The centroid estimator counts a partly hidden face as wholly hidden; "
        "the diagnosis below re-measures the exceptions with "
        + ("the exact VPA." if p.exact_census else "a converging estimator.")
    )


def _report_diagnosis(rep, config: Config, acc: _Measured) -> None:
    """The census of the exceptions: classes, the pair census and the VPA cross-check."""
    p: Table4Params = config.params
    thr = config.stats.thresholds
    labels = [threshold_label(t) for t in thr]
    diag = pd.concat(acc.diags, ignore_index=True)
    vpa = "exact" if p.exact_census else "converged"
    rep.heading("Winding-number diagnosis of the exceptions")
    if diag.empty:
        rep.text("No exceptions to diagnose.")
    else:
        rep.csv(diag, "diagnosis")
        frac = census.diagnosis_fractions(diag, thr, p.min_faces)
        rep.text(_scope_exact(labels) if p.exact_census else _scope_sampled(labels, p))
        rep.table(
            frac.rename(columns=_fraction_headers(vpa)),
            "Exception clusters per model, threshold and size (all, or ≥ min_faces faces), by "
            "the mechanism that accounts for them",
            csv="diagnosis_summary",
        )
        n, pct = census.class_shares(frac, max(thr))
        rep.claim(
            "“The lower bound may only be violated when a cluster's projected boundary has "
            "regions with a winding number greater than one.” (§4.3.3, Eq. 51)",
            f"over all {n} clusters with Δx > {labels[-1]} (all models): "
            f"{pct['w_ge_2']:.1f} % accounted for by w ≥ 2 regions, {pct['covered']:.1f} % need "
            f"a front region under a back-facing sheet, {pct['artifact']:.1f} % go with the "
            f"{vpa} VPA, {pct['neither']:.1f} % neither ({pct['w_ge_2_present']:.1f} % have "
            "some w ≥ 2 region)",
            "differs: w ≥ 2 is not necessary (a covered front region also violates the bound)"
            if pct["covered"] > 0
            else "reproduced",
        )
    if acc.pair_diags:
        every = pd.concat(acc.pair_diags, ignore_index=True)
        frac = census.diagnosis_fractions(every, thr, p.min_faces)
        frac = frac.rename(columns={"clusters": "pairs"})
        rep.table(
            frac[["model", "threshold", "size", "pairs", *census.CLASSES, "w_ge_2_present"]],
            "Exception pairs (cluster, direction) of "
            + ", ".join(f"{name} ({n} of {total} diagnosed)" for name, total, n in acc.pair_counts)
            + ", not only each cluster's worst direction (a seeded uniform sample where not "
            "all): the same diagnosis and classes (%)",
            csv="diagnosis_pairs_summary",
        )
    if acc.verdicts:
        rep.table(
            pd.concat(acc.verdicts, ignore_index=True),
            "Every exception pair (cluster, direction) of the centroid estimator judged by the "
            "exact VPA of every cluster: violated (an exception under the exact VPA too) or "
            "artifact; missed: exact exceptions the centroid estimator does not count (pairs)",
            csv="pair_verdicts",
        )
    if acc.checks:
        chk = pd.concat(acc.checks, ignore_index=True)
        rep.csv(chk, "diagnosis_crosscheck")
        rep.table(
            census.crosscheck_summary(chk),
            ("Exact VPA" if p.exact_census else "Converged VPA (2D layers)")
            + f" against the ray engine's stratified VPA (K={p.crosscheck_samples}) on "
            f"{p.crosscheck} random diagnosed pairs per model: (rays − {vpa})/A, and the share "
            f"whose class at Δx > {labels[-1]} is the same with either",
            csv="diagnosis_crosscheck_summary",
        )


def _scope_sampled(labels, p: Table4Params) -> str:
    return (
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
        f"Pairs left `neither` are re-estimated once with {census.REFINE_FACTOR}× the "
        "points per face (`refined`) and classified again. `w_ge_2_present` is the share "
        "with any region of w ≥ 2 (the rule read as presence only)."
    )


def _scope_exact(labels) -> str:
    return (
        f"Scope: every cluster with an exception (Δx > {labels[0]}), at its worst direction "
        "(the direction of its Δx_max); a cluster counts at threshold t when its Δx_max > t. "
        "Per pair, all exact (no sampling, `harness.exact_layers`): the areas α of the "
        "projected boundary's regions of each winding number w (Eq. 51), the VPA of the "
        "cluster alone (the excess left is e = SUPA − VPA), the area where w ≥ 1 but the "
        "nearest face is back-facing (`covered`), and the rest of the identity S·ω − VPA = "
        "Σ_{w≥2}(w−1)α + covered − ∫_{w≤0}(−w + [front nearest]). Classes, with no "
        f"tolerance beyond float rounding ({census.EXACT_ROUNDING:g}·A): `artifact` e/A ≤ t "
        "(the true VPA has no exception: the centroid estimator's error made it); else "
        "`w_ge_2` Σ_{w≥2}(w−1)α ≥ e; else `covered` (adding the covered area) ≥ e, which the "
        "identity guarantees, so `neither` is empty. `w_ge_2_present` is the share with any "
        "region of w ≥ 2 (the rule read as presence only)."
    )


def _fraction_headers(vpa: str) -> dict[str, str]:
    """Report headers of :func:`harness.census.diagnosis_fractions`' columns; ``vpa`` names
    the census's VPA (``exact`` or ``converged``) in the header of ``median_dx_converged``."""
    return {
        "w_ge_2": "w ≥ 2 (%)",
        "covered": "covered (%)",
        "artifact": "artifact (%)",
        "neither": "neither (%)",
        "w_ge_2_present": "w ≥ 2 present (%)",
        "median_dx": "median Δx",
        "median_dx_converged": f"median Δx {vpa}",
        "median_excess_w_ge_2": "median Σ(w−1)α/A",
        "median_covered": "median covered/A",
    }


def _report_form_factors(rep, config: Config, ff: pd.DataFrame, n_dirs: int) -> None:
    """Internal form factors against their bounds, per depth and per model."""
    rep.heading("Internal form factor bounds (Eqs. 69, 72)")
    rep.csv(summarize_form_factors(ff), "formfactor_by_depth")
    rep.table(
        census.form_factor_summary(ff),
        f"F_int from the main pass's {n_dirs} directions ({config.vpa.estimator} "
        f"VPA, per-cluster Σ_k VPA(ω_k)) against its bounds, tolerance "
        f"{ff.attrs['tol']:.3g}",
        csv="formfactor_summary",
    )
    rep.figure(
        plots.plot_ff_width_vs_depth(ff.assign(estimator=config.vpa.estimator)),
        "ff_width",
        "Internal form factor bound width (upper − lower) vs node depth.",
    )
