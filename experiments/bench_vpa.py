"""Benchmark of the shared-ray VPA engine (harness.vpa) against the per-cluster walk and embree.

Run ``.venv/bin/python -m experiments.bench_vpa [--models PATH] [--dirs 484]``. Writes under
``results/bench_vpa/``:

* ``models.csv``: per real ~100k-face model (each in a fresh process): seconds for the
  hierarchy, the attributes, all unoccluded estimators and the centroid VPA over the
  directions; rays cast against the naive count (Σ over clusters of front-facing faces ×
  directions) and their ratio; the engine's rays/s; the ray engine's own rays/s on the
  same first-cast rays (the first block's origins and directions, timed in the same
  process right after the engine), both through embreex's ``EmbreeScene.run``
  (``embreex_run_rays_per_s``, split over the same threads) and through the direct
  ``rtcIntersect1`` loop the engine uses (``direct_rays_per_s``), with whether the two
  give the same hits; peak resident memory.
* ``naive_vs_shared.csv``: the per-cluster walks (:func:`harness.vpa.naive.vpa_naive`) against the
  shared rays on a ~10k-face model, same directions, same samples, side by side: seconds,
  rays, speed ratio, and whether the visible counts agree exactly.
* ``error_vs_time.csv`` and ``error_vs_time.png``: centroid and stratified K = 1, 4, 16, 64
  against a stratified K = 256 reference on a 10–20k-face model: mean and 99th percentile
  of |VPA − VPA_ref| / A over all (cluster, direction) pairs and over the pairs where the
  reference sees self-occlusion (VPA < NUPA; elsewhere every estimator is exact), and seconds.

Numba compilation is excluded by a warm-up on a small procedural mesh in each process.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from experiments.common import peak_mb, save_png

REAL = ("happy_buddha_100k", "dragon_100k", "isis_94k", "igea_100k")
NAIVE_MODEL = ("fandisk_13k", "rocker_arm_20k")
ERROR_MODEL = ("fandisk_13k", "rocker_arm_20k")
OUT = Path("results/bench_vpa")


def _warm_up() -> None:
    from harness.hierarchy import build_hierarchy
    from harness.procedural import teacup
    from harness.vpa import vpa
    from harness.vpa.naive import vpa_naive

    m = teacup(8)
    t = build_hierarchy(m)
    d = np.array([[0.0, 0.6, 0.8], [0.0, 0.0, 1.0]])
    vpa(m, t, d)
    vpa(m, t, d, estimator="stratified", samples=2)
    vpa_naive(m, t, d)


def _first_cast_rays(mesh, tree, dirs):
    """Origins and directions of the engine's first casts for a block (centroid estimator)."""
    from harness.rays import launch_distance

    front = mesh.area_normals[tree.order] @ dirs.T > 0
    j, i = np.nonzero(front.T)
    w = dirs.astype(np.float32).astype(np.float64)[j]
    o = mesh.centroids[tree.order[i]] + launch_distance(mesh) * w
    return np.ascontiguousarray(o, np.float32), np.ascontiguousarray(w, np.float32)


def _embreex_run(mesh, o, d, threads: int) -> tuple[float, np.ndarray]:
    """Seconds for embreex's ``EmbreeScene.run`` to cast rays ``o``, ``d`` (split over
    ``threads`` threads; it releases the GIL), and the hit face ids."""
    from concurrent.futures import ThreadPoolExecutor

    from embreex.mesh_construction import TriangleMesh
    from embreex.rtcore_scene import EmbreeScene

    scene = EmbreeScene()
    TriangleMesh(scene, np.ascontiguousarray(mesh.triangles, np.float32))
    scene.run(o[:1], d[:1], output=1)  # commits the scene (builds its BVH)
    tf = np.full(len(o), np.inf, np.float32)
    face = np.empty(len(o), np.int32)
    cuts = np.linspace(0, len(o), threads + 1).astype(int)

    def run(k: int) -> None:
        s = slice(cuts[k], cuts[k + 1])
        face[s] = scene.run(o[s], d[s], dists=tf[s], output=1)["primID"]

    with ThreadPoolExecutor(threads) as pool:
        t = time.perf_counter()
        list(pool.map(run, range(threads)))
        return time.perf_counter() - t, face


def one_model(spec: str, models: str | None, n_dirs: int, threads: int) -> dict:
    """Time hierarchy, estimators and centroid VPA on one model (run in a fresh process)."""
    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.estimators import ESTIMATORS
    from harness.hierarchy import build_hierarchy
    from harness.models import resolve_model
    from harness.rays import RayScene
    from harness.vpa import vpa_blocks
    from harness.vpa.naive import naive_ray_count

    _warm_up()
    mesh = resolve_model(spec, models)
    dirs = sphere_directions(n_dirs) if int(np.sqrt(n_dirs)) ** 2 == n_dirs else None
    if dirs is None:
        dirs = sphere_directions(n_dirs, "fibonacci")
    base_mb = peak_mb()
    t0 = time.perf_counter()
    tree = build_hierarchy(mesh)
    t1 = time.perf_counter()
    attrs = compute_attributes(mesh, tree)
    t2 = time.perf_counter()
    for j0 in range(0, len(dirs), 32):
        for fn in ESTIMATORS.values():
            fn(attrs, dirs[j0 : j0 + 32])
    t3 = time.perf_counter()
    rays = 0
    cpu0 = time.process_time()
    for _, _, _, r in vpa_blocks(mesh, tree, dirs, threads=threads):
        rays += r
    t4 = time.perf_counter()
    cpu_vpa = time.process_time() - cpu0
    naive = naive_ray_count(mesh, tree, dirs)
    # the ray engine alone on the first block's first casts: embreex's own run, and the
    # direct rtcIntersect1 loop the engine uses, on the same rays and threads
    o, d = _first_cast_rays(mesh, tree, dirs[:32])
    embreex_s, embreex_face = _embreex_run(mesh, o, d, threads)
    with RayScene(mesh, threads) as scene:
        tf = np.full(len(o), np.inf, np.float32)
        tb = time.perf_counter()
        face, _ = scene.cast32(o, d, tf)
        direct_s = time.perf_counter() - tb
    return {
        "model": spec,
        "faces": mesh.n_faces,
        "nodes": tree.n_nodes,
        "max_depth": int(tree.depth.max()),
        "directions": len(dirs),
        "threads": threads,
        "hierarchy_s": t1 - t0,
        "attributes_s": t2 - t1,
        "estimators_s": t3 - t2,
        "vpa_centroid_s": t4 - t3,
        "vpa_cpu_s": cpu_vpa,
        "total_s": t4 - t0,
        "rays_cast": rays,
        "naive_rays": naive,
        "naive_over_cast": naive / rays,
        "rays_per_s": rays / (t4 - t3),
        "bare_rays": len(o),
        "embreex_run_rays_per_s": len(o) / embreex_s,
        "direct_rays_per_s": len(o) / direct_s,
        "direct_equals_embreex": bool(np.array_equal(face, embreex_face)),
        "peak_mb": peak_mb(),
        "peak_delta_mb": peak_mb() - base_mb,
    }


def naive_vs_shared(mesh, tree, dirs, threads: int) -> dict:
    """Per-cluster walks and shared rays on the same samples, side by side."""
    from harness.vpa import vpa_blocks
    from harness.vpa.naive import naive_ray_count, vpa_naive

    t0 = time.perf_counter()
    vn, nn, rays_naive = vpa_naive(mesh, tree, dirs, threads=threads)
    t1 = time.perf_counter()
    parts = list(vpa_blocks(mesh, tree, dirs, threads=threads, with_counts=True))
    t2 = time.perf_counter()
    n = np.concatenate([p[2] for p in parts], axis=1)
    v = np.concatenate([p[1] for p in parts], axis=1)
    return {
        "model": mesh.name,
        "faces": mesh.n_faces,
        "max_depth": int(tree.depth.max()),
        "directions": len(dirs),
        "naive_s": t1 - t0,
        "shared_s": t2 - t1,
        "speed_ratio": (t1 - t0) / (t2 - t1),
        "naive_walk_rays": rays_naive,
        "naive_count": naive_ray_count(mesh, tree, dirs),
        "shared_rays": sum(p[3] for p in parts),
        "counts_equal": bool(np.array_equal(n, nn)),
        "max_abs_vpa_diff": float(np.abs(v - vn).max()),
    }


def error_vs_time(mesh, tree, dirs, threads: int) -> pd.DataFrame:
    """Estimator error against a K = 256 stratified reference, and run time."""
    from harness.attributes import compute_attributes
    from harness.estimators import nupa
    from harness.vpa import vpa

    attrs = compute_attributes(mesh, tree)
    A = attrs.A[:, None]
    big = np.broadcast_to(tree.sizes[:, None] >= 16, (tree.n_nodes, len(dirs)))
    t0 = time.perf_counter()
    ref = vpa(mesh, tree, dirs, estimator="stratified", samples=256, seed=99, threads=threads)
    t_ref = time.perf_counter() - t0
    # pairs where the reference sees self-occlusion (elsewhere every estimator is exact)
    occluded = ref < nupa(attrs, dirs) * (1 - 1e-9)
    rows = []
    for est, k in [("centroid", 1), *(("stratified", k) for k in (1, 4, 16, 64))]:
        t0 = time.perf_counter()
        v = vpa(mesh, tree, dirs, estimator=est, samples=k, threads=threads)
        sec = time.perf_counter() - t0
        err = np.abs(v - ref) / A
        rows.append(
            {
                "model": mesh.name,
                "directions": len(dirs),
                "estimator": est,
                "samples": k,
                "seconds": sec,
                "mean_err": float(err.mean()),
                "p99_err": float(np.quantile(err, 0.99)),
                "mean_err_16plus": float(err[big].mean()),
                "occluded_pairs": int(occluded.sum()),
                "mean_err_occluded": float(err[occluded].mean()),
                "p99_err_occluded": float(np.quantile(err[occluded], 0.99)),
                "reference_seconds": t_ref,
            }
        )
    return pd.DataFrame(rows)


def plot_error(frame: pd.DataFrame, path: Path) -> None:
    """Mean error against seconds, one marker per estimator setting."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for est, g in frame.groupby("estimator"):
        y = g["mean_err_occluded"]
        ax.loglog(g["seconds"], y, "o-" if est == "stratified" else "s", label=est)
        for x, yy, k in zip(g["seconds"], y, g["samples"], strict=True):
            ax.annotate(f"K={k}", (x, yy), fontsize=8)
    ax.set_xlabel("seconds (2 threads)")
    ax.set_ylabel("mean |VPA − VPA(K=256)| / A, occluded pairs")
    ax.set_title(f"{frame['model'].iloc[0]}, {frame['directions'].iloc[0]} directions")
    ax.legend()
    save_png(fig, path)


def _prepared(names, models):
    """``(mesh, tree)`` of the first of ``names`` on the search path, kernels compiled; or None."""
    from harness.hierarchy import build_hierarchy
    from harness.models import find_model, resolve_model

    name = next((n for n in names if find_model(n, models) is not None), None)
    if name is None:
        return None
    _warm_up()
    mesh = resolve_model(name, models)
    return mesh, build_hierarchy(mesh)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", help="model search path (default $HARNESS_MODEL_PATH)")
    ap.add_argument("--dirs", type=int, default=484, help="directions for the 100k models")
    ap.add_argument("--naive-dirs", type=int, default=8, help="directions, naive vs shared")
    ap.add_argument("--error-dirs", type=int, default=16, help="directions, error vs time")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", choices=["models", "naive", "error"], help="run one part")
    ap.add_argument("--one", help=argparse.SUPPRESS)  # internal: one model, JSON on stdout
    args = ap.parse_args(argv)
    if args.one:
        print(json.dumps(one_model(args.one, args.models, args.dirs, args.threads)))
        return 0
    logging.basicConfig(level=logging.WARNING)
    from harness.directions import sphere_directions
    from harness.io import atomic_write_csv
    from harness.models import find_model

    if args.only in (None, "models"):
        rows = []
        for name in REAL:
            if find_model(name, args.models) is None:
                print(f"skip {name}: not on the model search path")
                continue
            cmd = [sys.executable, "-m", "experiments.bench_vpa", "--one", name]
            cmd += ["--dirs", str(args.dirs), "--threads", str(args.threads)]
            if args.models:
                cmd += ["--models", args.models]
            out = subprocess.run(cmd, capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(pd.DataFrame(rows[-1:]).to_string(index=False))
        if rows:
            atomic_write_csv(OUT / "models.csv", pd.DataFrame(rows))
    if args.only in (None, "naive"):
        prepared = _prepared(NAIVE_MODEL, args.models)
        if prepared:
            mesh, tree = prepared
            dirs = sphere_directions(args.naive_dirs, "fibonacci")
            frame = pd.DataFrame([naive_vs_shared(mesh, tree, dirs, args.threads)])
            print(frame.to_string(index=False))
            atomic_write_csv(OUT / "naive_vs_shared.csv", frame)
    if args.only in (None, "error"):
        prepared = _prepared(ERROR_MODEL, args.models)
        if prepared:
            mesh, tree = prepared
            frame = error_vs_time(
                mesh, tree, sphere_directions(args.error_dirs, "fibonacci"), args.threads
            )
            print(frame.to_string(index=False))
            atomic_write_csv(OUT / "error_vs_time.csv", frame)
            plot_error(frame, OUT / "error_vs_time.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
