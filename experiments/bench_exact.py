"""Benchmark of the exact VPA (harness.exact): Table 4 end to end, and the sampling estimators'
true error against it.

Run ``.venv/bin/python -m experiments.bench_exact [--model happy_buddha_100k] [--dirs 484]
[--error-dirs 16] [--ks 1,4,16,64] [--pipeline-only]``. Writes under ``results/bench_exact/``:

* ``pipeline.csv``: the Table 4 pipeline (:func:`harness.pipeline.run_exceptions`) on one
  ~100k-face statue, every direction, once with ``centroid`` and once with ``exact``, each
  in a fresh process (numba compilation excluded by a warm-up): wall and CPU seconds, the
  same per stage (``hierarchy_*``, ``attributes_*``, ``rays_stats_*``: the VPA pass with
  the statistics, ``frame_*``), peak resident memory, the (face, occluder) pairs clipped
  and pairs/s/core (pairs over the exact run's CPU seconds), the exact/centroid time
  ratio, and the Table 4 rates (``--pipeline-only``: only this).
* ``error.csv`` and ``error.png``: on ``--error-dirs`` of the directions (every k-th),
  centroid and stratified K against exact: seconds, mean and 99th percentile of
  |VPA − exact| / A over all (cluster, direction) pairs and over the occluded ones (exact
  VPA below the projected front area), and the Table 4 rates (% of pairs with Δx > t over
  all nodes) with each estimator beside the exact ones.
* ``bounds.csv`` (``--bounds-only``, ``--model`` may list several): on the same directions,
  the exact VPA's pairs that are NaN, negative or above the cluster's projected front area
  (each should be 0).
* ``census.csv`` (``--census 500,2000``): the cost of the census of the model's exception
  pairs (:func:`harness.census.diagnose_and_classify`) on seeded samples of that many pairs
  of all ``--dirs`` directions, exact and sampled (16/64 points per face) side by side in
  one process: CPU and wall seconds, CPU ms per pair, the exact census's first stage (the
  winding regions, ``regions_cpu_s``; the rest is the exact layers), the pairs left
  ``neither`` (0 when exact) and the class shares at the largest threshold.
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

OUT = Path("results/bench_exact")
THRESHOLDS = (0.0, 0.001, 0.01)


def _warm_up() -> None:
    from harness.exact import exact_vpa
    from harness.hierarchy import build_hierarchy
    from harness.pipeline import run_exceptions
    from harness.procedural import teacup
    from harness.vpa import vpa

    m = teacup(8)
    t = build_hierarchy(m)
    d = np.array([[0.0, 0.6, 0.8], [0.0, 0.0, 1.0]])
    exact_vpa(m, t, d)
    vpa(m, t, d)
    vpa(m, t, d, estimator="stratified", samples=4)
    for estimator in ("centroid", "exact"):  # the pipeline's fused statistics kernels too
        run_exceptions(m, _config(estimator, 4, 1), progress=False)


def _config(estimator: str, n_dirs: int, threads: int):
    from harness.config import Config, DirectionsConfig, StatsConfig, VpaConfig

    return Config(
        experiment="exceptions",
        name="bench",
        directions=DirectionsConfig(count=n_dirs, method="stratified"),
        vpa=VpaConfig(estimator=estimator, threads=threads),
        stats=StatsConfig(thresholds=THRESHOLDS),
    )


def _pipeline(model: str, estimator: str, n_dirs: int, threads: int) -> dict:
    """One end-to-end Table 4 pass (in this process): times, memory and the summary row."""
    from harness.models import resolve_model
    from harness.pipeline import run_exceptions
    from harness.stages import Stages

    _warm_up()
    mesh = resolve_model(model)
    cfg = _config(estimator, n_dirs, threads)
    stages = Stages(progress=False)
    w0, c0 = time.perf_counter(), time.process_time()
    summary, _ = run_exceptions(mesh, cfg, progress=False, stages=stages)[:2]
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    keep = {k: v for k, v in summary.items() if isinstance(v, int | float | str)}
    per_stage = {
        f"{r['stage']}_{k}": r[k] for r in stages.rows for k in ("wall_s", "cpu_s")
    }  # hierarchy, attributes, rays_stats (the VPA pass and statistics), frame
    return {"wall_s": wall, "cpu_s": cpu, "peak_mb": peak, **per_stage, **keep}


def _in_process(model: str, estimator: str, n_dirs: int, threads: int) -> dict:
    cmd = [sys.executable, "-m", "experiments.bench_exact", "--one", estimator, "--model", model,
           "--dirs", str(n_dirs), "--threads", str(threads)]  # fmt: skip
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def bench_pipeline(model: str, n_dirs: int, threads: int) -> pd.DataFrame:
    rows = [_in_process(model, est, n_dirs, threads) for est in ("centroid", "exact")]
    df = pd.DataFrame(rows)
    cen = df.set_index("estimator").loc["centroid"]
    df["ratio_to_centroid_wall"] = df["wall_s"] / cen["wall_s"]
    df["ratio_to_centroid_cpu"] = df["cpu_s"] / cen["cpu_s"]
    if "pairs_clipped" in df:
        df["pairs_per_s_per_core"] = df["pairs_clipped"] / df["cpu_s"]
    return df


def _rates(vpa, supa_, area) -> dict:
    with np.errstate(divide="ignore", invalid="ignore"):
        dx = np.where(area[:, None] > 0, (supa_ - vpa) / area[:, None], 0.0)
    return {f"pct_gt_{t:g}": 100 * float((dx > t + 1e-9).mean()) for t in THRESHOLDS}


def bench_error(model: str, n_dirs: int, every: int, ks: list[int], threads: int) -> pd.DataFrame:
    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.estimators import supa
    from harness.exact import exact_vpa
    from harness.hierarchy import build_hierarchy
    from harness.models import resolve_model
    from harness.vpa import vpa

    _warm_up()
    mesh = resolve_model(model)
    tree = build_hierarchy(mesh)
    attrs = compute_attributes(mesh, tree)
    dirs = sphere_directions(n_dirs)[::every]
    area = np.asarray(attrs.A, np.float64)
    t0 = time.perf_counter()
    ex = exact_vpa(mesh, tree, dirs, threads=threads)
    t_exact = time.perf_counter() - t0
    s = supa(attrs, dirs)
    front = tree.range_sums(np.clip(mesh.area_normals @ dirs.T, 0, None))
    occluded = ex < front - 1e-9 * area[:, None]
    rows = [{"estimator": "exact", "samples": 1, "seconds": t_exact, **_rates(ex, s, area)}]
    for est, k in [("centroid", 1), *(("stratified", k) for k in ks)]:
        t0 = time.perf_counter()
        v = vpa(mesh, tree, dirs, estimator=est, samples=k, threads=threads)
        sec = time.perf_counter() - t0
        err = np.abs(v - ex) / np.maximum(area, 1e-300)[:, None]
        rows.append({
            "estimator": est, "samples": k, "seconds": sec,
            "mean_err": float(err.mean()), "p99_err": float(np.quantile(err, 0.99)),
            "mean_err_occluded": float(err[occluded].mean()),
            "p99_err_occluded": float(np.quantile(err[occluded], 0.99)),
            **_rates(v, s, area),
        })  # fmt: skip
    df = pd.DataFrame(rows)
    df.insert(0, "model", model)
    df.insert(1, "directions", len(dirs))
    df["occluded_pairs"] = int(occluded.sum())
    df["pairs"] = int(occluded.size)
    return df


def bench_bounds(model: str, n_dirs: int, every: int, threads: int) -> pd.DataFrame:
    """Counts over every (cluster, direction) pair of the exact VPA that is NaN, negative or
    above the cluster's projected front area Σ (a_f·ω)⁺ (each should be zero)."""
    from harness.directions import sphere_directions
    from harness.exact import exact_vpa
    from harness.hierarchy import build_hierarchy
    from harness.models import resolve_model

    _warm_up()
    mesh = resolve_model(model)
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(n_dirs)[::every]
    ex = exact_vpa(mesh, tree, dirs, threads=threads)
    per_face = np.clip(mesh.area_normals[tree.order] @ dirs.T, 0, None)
    csum = np.vstack([np.zeros(len(dirs)), np.cumsum(per_face, axis=0)])
    front = csum[tree.end] - csum[tree.start]
    slack = 1e-12 * np.abs(csum[-1])[None, :]  # the prefix sums' rounding
    return pd.DataFrame([{
        "model": model, "directions": len(dirs), "pairs": int(ex.size),
        "nan": int(np.isnan(ex).sum()), "negative": int((ex < 0).sum()),
        "above_front": int((ex > front + slack).sum()),
    }])  # fmt: skip


def bench_census(model: str, n_dirs: int, ns: list[int], threads: int) -> pd.DataFrame:
    """CPU and wall seconds of the exact and the sampled census on ``ns`` seeded exception
    pairs of ``model`` (the centroid pass's, as :func:`harness.census.exception_pairs`)."""
    from harness import census
    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.hierarchy import build_hierarchy
    from harness.models import resolve_model
    from harness.winding_batch import diagnose_exceptions

    _warm_up()
    mesh = resolve_model(model)
    tree = build_hierarchy(mesh)
    dirs = sphere_directions(n_dirs)
    pairs = census.exception_pairs(mesh, tree, compute_attributes(mesh, tree), dirs,
                                   _config("centroid", n_dirs, threads))  # fmt: skip
    top = f"class_gt_{max(THRESHOLDS):g}"
    rows = []
    for i, n in enumerate(ns):
        sub = census.sample_pairs(pairs, n, 0).reset_index(drop=True)
        for exact in (True, False) if i == 0 else ():  # compile outside the timings
            census.diagnose_and_classify(mesh, tree, sub[:2], dirs, THRESHOLDS,
                                         census.Convergence(), exact, threads)  # fmt: skip
        c0 = time.process_time()
        diagnose_exceptions(mesh, tree, sub, dirs, 0)
        regions = time.process_time() - c0
        for exact in (True, False):
            w0, c0 = time.perf_counter(), time.process_time()
            diag = census.diagnose_and_classify(mesh, tree, sub, dirs, THRESHOLDS,
                                                census.Convergence(), exact, threads)  # fmt: skip
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            cls = diag.filter(like="class_gt_")
            shares = diag.loc[diag[top] != "", top].value_counts(normalize=True) * 100
            rows.append({
                "model": model, "directions": n_dirs, "exception_pairs": len(pairs),
                "pairs": len(sub), "mean_faces": float(sub["faces"].mean()),
                "census": "exact" if exact else "sampled", "cpu_s": cpu, "wall_s": wall,
                "cpu_ms_per_pair": 1e3 * cpu / len(sub),
                "regions_cpu_s": regions if exact else np.nan,
                "neither": int((cls == "neither").any(axis=1).sum()),
                **{f"pct_{c}_gt_{max(THRESHOLDS):g}": float(shares.get(c, 0.0))
                   for c in census.CLASSES},
            })  # fmt: skip
    return pd.DataFrame(rows)


def _plot(err: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from experiments.common import save_png

    fig, ax = plt.subplots(figsize=(5, 3.5))
    e = err[err["estimator"] != "exact"]
    for est, g in e.groupby("estimator"):
        ax.loglog(g["seconds"], g["mean_err_occluded"], "o-", label=est)
        for _, r in g.iterrows():
            ax.annotate(f"K={r['samples']}", (r["seconds"], r["mean_err_occluded"]), fontsize=7)
    ax.set_xlabel("seconds")
    ax.set_ylabel("mean |VPA − exact| / A (occluded pairs)")
    ax.legend()
    save_png(fig, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="happy_buddha_100k")
    ap.add_argument("--dirs", type=int, default=484)
    ap.add_argument("--error-dirs", type=int, default=16, help="directions of the error study")
    ap.add_argument("--ks", default="1,4,16,64")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-pipeline", action="store_true")
    ap.add_argument("--pipeline-only", action="store_true", help="only write pipeline.csv")
    ap.add_argument("--bounds-only", action="store_true", help="only write bounds.csv")
    ap.add_argument("--census", help="only write census.csv, on these pair sample sizes")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if a.one:
        print(json.dumps(_pipeline(a.model, a.one, a.dirs, a.threads)))
        return 0
    OUT.mkdir(parents=True, exist_ok=True)
    from harness.io import atomic_write_csv

    every = max(1, a.dirs // a.error_dirs)
    if a.census:
        c = bench_census(a.model, a.dirs, [int(n) for n in a.census.split(",")], a.threads)
        atomic_write_csv(OUT / "census.csv", c)
        print(c.to_string(index=False))
        return 0
    if a.bounds_only:
        b = pd.concat([bench_bounds(m, a.dirs, every, a.threads) for m in a.model.split(",")])
        atomic_write_csv(OUT / "bounds.csv", b)
        print(b.to_string(index=False))
        return 0
    if not a.skip_pipeline:
        pipe = bench_pipeline(a.model, a.dirs, a.threads)
        atomic_write_csv(OUT / "pipeline.csv", pipe)
        cols = ["estimator", "wall_s", "cpu_s", "peak_mb", "pairs_clipped",
                "pairs_per_s_per_core", "ratio_to_centroid_wall", "ratio_to_centroid_cpu",
                "rays_stats_cpu_s",
                "pct_gt_0", "pct_gt_0.01"]  # fmt: skip
        print(pipe[[c for c in cols if c in pipe]].to_string(index=False))
        if a.pipeline_only:
            return 0
    err = bench_error(a.model, a.dirs, every, [int(k) for k in a.ks.split(",")], a.threads)
    atomic_write_csv(OUT / "error.csv", err)
    _plot(err, OUT / "error.png")
    print(err.to_string(index=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
