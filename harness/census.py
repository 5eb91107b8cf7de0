"""Census of Table 4's bound exceptions: which mechanism accounts for each one.

An exception is a (cluster, direction) pair with Δx = (SUPA − VPA)/A > t.
Each pair is diagnosed (:func:`diagnose_and_classify`) by the exact areas of the
projected boundary's regions of winding ≥ 2 (:func:`harness.winding_batch.diagnose_exceptions`),
the front-facing area covered by a back-facing sheet and the VPA of the cluster alone,
both exact (:func:`harness.exact_layers.exact_layers`; sampled on request), then
:func:`classify` names the mechanism that accounts for the excess at each threshold.
:func:`crosscheck_vpa` compares the census's VPA with the ray engine's on a random
subset; :func:`cluster_form_factors` gives the internal form factor bounds from the
per-cluster sums of the main pass.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from harness import select
from harness.attributes import ClusterAttrs
from harness.config import Config
from harness.errors import HarnessError
from harness.formfactor import internal_form_factors
from harness.mesh import Mesh
from harness.stats import threshold_label
from harness.tree import ClusterTree
from harness.winding_batch import BATCH_FLOATS, BATCH_INTS, diagnose_exceptions

log = logging.getLogger(__name__)

#: Classes of :func:`classify`, in the order they are tried.
CLASSES = ("w_ge_2", "covered", "artifact", "neither")

#: Resolution of the exact census (a fraction of the cluster's area): float64 rounding of
#: exact areas only (the winding identity holds to ~1e-13·A, tests/test_exact_census.py).
EXACT_ROUNDING = 1e-9

#: Points per face are multiplied by this for the pairs no mechanism accounts for.
REFINE_FACTOR = 16

#: The thesis's Table 4 (percentages at Δx > 0, 0.001, 0.01; avg. max; largest max ≥ 16 faces).
THESIS = {
    "happy_buddha_100k": ("Buddha", (0.52, 0.44, 0.20), 0.0043, 0.066),
    "dragon_100k": ("Dragon", (0.38, 0.32, 0.14), 0.0034, 0.087),
    "isis_94k": ("Isis", (0.24, 0.18, 0.05), 0.0015, 0.068),
}

#: The thesis's claim on Table 4: no model above this percentage at the last threshold.
THESIS_MAX_PCT = 0.2


@dataclass(frozen=True)
class Convergence:
    """Sampling of the converged per-cluster VPA of the diagnosis.

    Clusters of at least ``min_faces`` faces use ``samples`` points per face,
    smaller ones (cheap and noisier) ``samples_small``; both square numbers.
    ``tol`` (a fraction of the cluster's area) is the estimate's resolution,
    see :func:`classify`.
    """

    samples: int = 16
    samples_small: int = 64
    min_faces: int = 16
    tol: float = 0.002

    def check(self) -> None:
        """Reject settings the diagnosis cannot run (before a long pass)."""
        square_side(self.samples), square_side(self.samples_small)
        if not self.tol >= 0:
            raise HarnessError(f"table4: converge_tol must be >= 0, got {self.tol}")

    def refined(self) -> Convergence:
        """The same with :data:`REFINE_FACTOR` × the points per face."""
        return Convergence(
            REFINE_FACTOR * self.samples,
            REFINE_FACTOR * self.samples_small,
            self.min_faces,
            self.tol,
        )


def square_side(samples: int) -> int:
    """``n`` with ``n² = samples`` (points per face on an n × n sub-triangle grid)."""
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
    """:func:`~harness.winding_batch.diagnose_exceptions` of each pair, sampled per cluster size.

    Pairs (``cluster``, ``direction``, ``faces``) of clusters with at least
    ``min_faces`` faces use ``converge_samples`` points per face, smaller
    ones ``converge_samples_small``; ``vpa_layers`` is then the converged VPA
    of the cluster alone. Rows come back in the order of ``pairs``.
    """
    big = pairs["faces"].to_numpy() >= min_faces
    parts = [
        diagnose_exceptions(mesh, tree, pairs[mask], dirs, samples=square_side(k))
        for mask, k in ((big, converge_samples), (~big, converge_samples_small))
    ]
    return pd.concat(parts).loc[pairs.index]


def classify(
    diag: pd.DataFrame,
    thresholds: tuple[float, ...],
    tol: float,
    vpa: str = "vpa_layers",
    covered: str = "covered_w_pos_area",
    over: str = "excess_w_ge_2",
) -> pd.DataFrame:
    """Which mechanism accounts for each diagnosed exception, per threshold.

    With ``e = (SUPA − VPA_conv)`` the excess left under the converged VPA
    (column ``vpa``; the exact census passes ``vpa_exact``, ``covered_exact``,
    ``excess_w_ge_2_exact`` and ``tol`` = :data:`EXACT_ROUNDING`) and ``A`` the cluster's
    area, ``S·ω − VPA ≤ Σ_{w≥2}(w − 1)α + covered`` (:mod:`harness.winding`) says what geometry can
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
    e = supa - diag[vpa].to_numpy()
    w2 = diag[over].to_numpy()
    cov = diag[covered].to_numpy()
    out = diag.assign(excess_converged=e, dx_converged=e / area)
    slack = e - tol * area
    for t in thresholds:
        cls = np.select(
            [e / area <= t + tol, w2 >= slack, w2 + cov >= slack],
            ["artifact", "w_ge_2", "covered"],
            "neither",
        )
        lab = threshold_label(t)
        out[f"class_gt_{lab}"] = np.where(diag[f"exc_gt_{lab}"], cls, "")
    return out


def worst_pairs(
    clusters: pd.DataFrame, area: np.ndarray, thresholds: tuple[float, ...]
) -> pd.DataFrame:
    """Each cluster with an exception at the smallest threshold, at its worst direction.

    ``clusters`` is :func:`harness.pipeline.run_exceptions`'s per-cluster frame,
    ``area`` (C,) the cluster areas. Columns as :func:`diagnose_pairs` takes them.
    """
    sub = clusters[clusters[f"n_exc_gt_{threshold_label(min(thresholds))}"].to_numpy() > 0]
    return pd.DataFrame(
        {
            "cluster": sub["cluster"].to_numpy(np.int64),
            "direction": sub["dx_argmax"].to_numpy(np.int64),
            "faces": sub["faces"].to_numpy(np.int64),
            "dx": sub["dx_max"].to_numpy(),
            "area": area[sub["cluster"].to_numpy(np.int64)],
            **{
                f"exc_gt_{t}": sub[f"n_exc_gt_{t}"].to_numpy() > 0
                for t in map(threshold_label, thresholds)
            },
        }
    )


def exception_pairs(
    mesh: Mesh, tree: ClusterTree, attrs: ClusterAttrs, dirs: np.ndarray, config: Config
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


def pair_verdicts(
    mesh: Mesh, tree: ClusterTree, attrs: ClusterAttrs, dirs: np.ndarray, config: Config
) -> pd.DataFrame:
    """Every exception pair (cluster, direction) of the centroid estimator judged by the exact VPA.

    The centroid and the exact VPA of every cluster (:func:`harness.vpa.vpa_blocks`, one
    block of directions at a time, in lockstep) against the public SUPA: a pair the
    centroid estimator counts at threshold t (Δx > t + eps, as :func:`exception_pairs`) is
    *violated* if the exact Δx is above ``t +`` :data:`EXACT_ROUNDING` too, else an
    *artifact* — the rule of :func:`classify` with the exact VPA, so on the pairs the exact
    census diagnoses ``violated`` = ``w_ge_2`` + ``covered`` and ``artifact`` agree. The
    violated pairs' mechanism (w ≥ 2 or covered front) needs the layer terms
    (:func:`diagnose_and_classify`); this verdict needs only the two VPAs.

    Returns
    -------
    DataFrame
        One row per threshold: ``threshold``, ``pairs`` (cluster × direction),
        ``exceptions`` (centroid), ``violated``, ``artifact``, ``missed`` (exact exceptions
        the centroid estimator does not count), ``exact_exceptions``.
    """
    from harness.estimators import supa
    from harness.vpa import vpa_blocks

    thr, eps = config.stats.thresholds, config.stats.eps
    A = np.asarray(attrs.A, dtype=np.float64)
    counts = np.zeros((len(thr), 4), np.int64)  # exceptions, violated, artifact, missed
    args = (mesh, tree, dirs)
    kw = {"threads": config.vpa.threads, "block": config.stats.block}
    blocks = zip(vpa_blocks(*args, **kw), vpa_blocks(*args, "exact", **kw), strict=True)
    for (sl, vpa_c, _, _), (sl_e, vpa_e, _, _) in blocks:
        if sl != sl_e:
            raise HarnessError(f"pair_verdicts: blocks {sl} and {sl_e} differ")
        s = supa(attrs, dirs[sl])
        with np.errstate(divide="ignore", invalid="ignore"):
            dx_c = np.where(A[:, None] > 0, (s - vpa_c) / A[:, None], 0.0)
            dx_e = np.where(A[:, None] > 0, (s - vpa_e) / A[:, None], 0.0)
        for i, t in enumerate(thr):
            exc, true = dx_c > t + eps, dx_e > t + EXACT_ROUNDING
            counts[i] += (exc.sum(), (exc & true).sum(), (exc & ~true).sum(), (~exc & true).sum())
    out = pd.DataFrame(counts, columns=["exceptions", "violated", "artifact", "missed"])
    out.insert(0, "pairs", len(A) * len(dirs))
    out.insert(0, "threshold", [threshold_label(t) for t in thr])
    out["exact_exceptions"] = out["violated"] + out["missed"]
    return out


def sample_pairs(pairs: pd.DataFrame, n: int, seed: int) -> pd.DataFrame:
    """A seeded uniform sample of ``n`` rows of ``pairs`` in their order (all if ``n`` is 0)."""
    if 0 < n < len(pairs):
        rng = np.random.default_rng(seed)
        pairs = pairs.iloc[np.sort(rng.choice(len(pairs), n, replace=False))]
    return pairs


def diagnose_and_classify(
    mesh: Mesh,
    tree: ClusterTree,
    pairs: pd.DataFrame,
    dirs: np.ndarray,
    thresholds: tuple[float, ...],
    conv: Convergence,
    exact: bool = True,
    threads: int = 2,
) -> pd.DataFrame:
    """Diagnose and :func:`classify` ``pairs`` of one mesh, exactly or by sampling.

    With ``exact`` (the default), no sampling: the exact region areas plus the exact layer
    terms of :func:`harness.exact_layers.exact_layers` (``vpa_exact``, ``covered_exact``,
    …), and :func:`classify` on them with only :data:`EXACT_ROUNDING` of slack. By the
    winding identity no exception is then left ``neither``.

    Otherwise ``conv`` samples the cluster's layers; pairs left ``neither`` at any
    threshold are diagnosed again with :meth:`Convergence.refined` sampling (a sampled VPA
    a little low is the only way the bound's inequality can fail) and classified again;
    ``refined`` marks them.
    """
    if exact:
        from harness.exact_layers import exact_layers

        diag = exact_layers(mesh, tree, diagnose_exceptions(mesh, tree, pairs, dirs, 0), dirs,
                            threads)  # fmt: skip
        diag = classify(diag, thresholds, EXACT_ROUNDING, "vpa_exact", "covered_exact",
                        "excess_w_ge_2_exact")  # fmt: skip
        diag["refined"] = False
        log.info("%s: %d exception pairs diagnosed exactly", mesh.name, len(diag))
        return diag
    diag = diagnose_pairs(mesh, tree, pairs, dirs, conv.samples, conv.samples_small, conv.min_faces)
    diag = classify(diag, thresholds, conv.tol)
    redo = (diag.filter(like="class_gt_") == "neither").any(axis=1).to_numpy()
    diag["refined"] = redo
    if redo.any():
        fine = conv.refined()
        again = diagnose_pairs(
            mesh, tree, pairs[redo], dirs, fine.samples, fine.samples_small, fine.min_faces
        )
        cols = [*BATCH_FLOATS, *BATCH_INTS]
        diag.loc[redo, cols] = again[cols].to_numpy()
        diag = classify(diag, thresholds, conv.tol)
    log.info("%s: %d exception pairs diagnosed, %d refined", mesh.name, len(diag), redo.sum())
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
    with ``vpa_rays`` instead). For an exact census (``vpa_exact`` in ``diag``) the rays
    are compared with the exact VPA and classified on the exact columns.
    """
    rng = np.random.default_rng(rng)
    pick = np.sort(rng.choice(len(diag), min(n, len(diag)), replace=False))
    sub = diag.iloc[pick]
    rays = [
        select.cluster_vpa(mesh, tree.faces_of(int(c)), dirs[[k]], "stratified", samples)[0]
        for c, k in zip(sub["cluster"], sub["direction"], strict=True)
    ]
    vpa = "vpa_exact" if "vpa_exact" in diag.columns else "vpa_layers"
    if vpa == "vpa_exact":  # the exact census: rays against the exact VPA
        alt = classify(sub.assign(**{vpa: rays}), thresholds, tol, vpa, "covered_exact",
                       "excess_w_ge_2_exact")  # fmt: skip
    else:
        alt = classify(sub.assign(vpa_layers=rays), thresholds, tol)
    col = f"class_gt_{threshold_label(max(thresholds))}"
    return sub.assign(
        vpa_rays=rays,
        diff=(np.asarray(rays) - sub[vpa]) / sub["area"],
        same_class=alt[col] == sub[col],
    )


def crosscheck_summary(checks: pd.DataFrame) -> pd.DataFrame:
    """Per model: pairs, median, median |·| and 95th percentile |·| of ``diff``, same class %."""
    per = (
        checks.groupby("model", sort=False)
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
    return per


def diagnosis_fractions(
    diag: pd.DataFrame, thresholds: tuple[float, ...], min_faces: int = 16
) -> pd.DataFrame:
    """Per model, threshold and size: the share of exception clusters in each class.

    Classes are those of :func:`classify`; rows for all clusters (``size`` =
    ``all``) and for those of at least ``min_faces`` faces. Also, for comparison
    with the thesis's rule read as presence only, the share with any region of
    w ≥ 2 (``w_ge_2_present``), and magnitudes: the medians of Δx, of Δx under the
    census's VPA (``median_dx_converged``: the exact VPA in the exact census) and of the
    two mechanisms' areas over the cluster's area.
    """
    exact = "covered_exact" in diag.columns  # the exact census's columns
    cov_col = "covered_exact" if exact else "covered_w_pos_area"
    w2_col = "excess_w_ge_2_exact" if exact else "excess_w_ge_2"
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
                        "median_excess_w_ge_2": (sub[w2_col] / sub["area"]).median(),
                        "median_covered": (sub[cov_col] / sub["area"]).median(),
                    }
                )
    return pd.DataFrame(rows)


def class_shares(frac: pd.DataFrame, threshold: float) -> tuple[int, dict[str, float]]:
    """Clusters and the share (%) of each class, pooled over models, at ``threshold``.

    ``frac`` is :func:`diagnosis_fractions`' frame; its ``size = all`` rows are
    weighted by their cluster counts. Keys: :data:`CLASSES` and ``w_ge_2_present``;
    every share is NaN when no cluster has an exception at ``threshold``.
    """
    top = frac[(frac["threshold"] == threshold) & (frac["size"] == "all")]
    n = top["clusters"].to_numpy(float)
    total = n.sum()
    pct = {
        c: float((n * top[c]).sum() / total) if total > 0 else float("nan")
        for c in (*CLASSES, "w_ge_2_present")
    }
    return int(n.sum()), pct


def cluster_form_factors(
    attrs: ClusterAttrs, tree: ClusterTree, clusters: pd.DataFrame, n_dirs: int
) -> pd.DataFrame:
    """Internal form factor bounds of every cluster from the main pass's per-cluster sums.

    ``clusters`` is :func:`harness.pipeline.run_exceptions`' frame (``vpa_sum``,
    ``supa_sum`` over ``n_dirs`` equal-area directions); see
    :func:`harness.formfactor.internal_form_factors`. Adds ``depth``, ``n_faces``.
    """
    a = attrs
    ff = internal_form_factors(
        a.A, a.S, a.nupa_obb, clusters["vpa_sum"].to_numpy(), n_dirs, a.side_areas,
        clusters["supa_sum"].to_numpy(),
    )  # fmt: skip
    ff["depth"] = tree.depth
    ff["n_faces"] = tree.sizes
    return ff


def form_factor_summary(ff: pd.DataFrame) -> pd.DataFrame:
    """Per model: clusters of positive area, % outside / above / below the bounds, means."""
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
    return per


def thesis_side_by_side(
    table: pd.DataFrame, thresholds: tuple[float, ...], min_faces: int
) -> pd.DataFrame:
    """Table 4 rows, all nodes and internal, beside the thesis's (:data:`THESIS`) per model.

    ``table`` is :func:`harness.pipeline.table4_frame`'s; columns ``model``,
    ``source``, ``% Δx><t>`` per threshold, ``avg max`` and ``max (≥16 f)``.
    """
    labels = [threshold_label(t) for t in thresholds]
    names = [f"% Δx>{t}" for t in labels] + ["avg max", "max (≥16 f)"]
    rows = []
    for r in table.to_dict("records"):
        name, pct, avg, big = THESIS.get(r["model"], ("—", (np.nan,) * 3, np.nan, np.nan))
        for src, vals in (
            (
                f"measured, all nodes ({r['estimator']})",
                [r[f"pct_gt_{t}"] for t in labels] + [r["avg_max_all"], r[f"max_ge{min_faces}"]],
            ),
            (
                f"measured, internal ({r['estimator']})",
                [r[f"pct_internal_gt_{t}"] for t in labels] + [r["avg_max_exc"], np.nan],
            ),
        ):
            rows.append({"model": r["model"], "source": src, **dict(zip(names, vals, strict=True))})
        if name != "—" and r["estimator"] == "centroid":
            rows.append(
                {
                    "model": r["model"],
                    "source": f"thesis ({name})",
                    **dict(zip(names, [*pct, avg, big], strict=True)),
                }
            )
    return pd.DataFrame(rows)


def exception_rates(side: pd.DataFrame, thresholds: tuple[float, ...]) -> pd.DataFrame:
    """:func:`thesis_side_by_side` as long rows (model, source, threshold, percent) to plot."""
    labels = [threshold_label(t) for t in thresholds]
    bars = side.melt(
        id_vars=["model", "source"],
        value_vars=[f"% Δx>{t}" for t in labels],
        var_name="threshold",
        value_name="percent",
    )
    bars["threshold"] = bars["threshold"].str.replace("% Δx>", "").astype(float)
    return bars
