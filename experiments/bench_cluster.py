"""Benchmark of the face cluster hierarchy build (no cache).

Run ``.venv/bin/python -m experiments.bench_cluster [--models PATH]``. Builds
the hierarchy of every real ~100k-face model found on the model search path
and of bumpy procedural grids of 100,352 faces (224x224, the size of the grid
the original ``qcluster`` was timed on, docs/math.md §14) and 500,000
faces (500x500), each in a fresh process, and writes
``results/bench_cluster/bench_cluster.csv``: model, faces, nodes, seconds
(wall clock of the whole :func:`~harness.hierarchy.build_hierarchy` call,
numba compilation excluded by a warm-up on a tiny mesh first), cpu_seconds
(the same call's process CPU time: less noisy on a shared machine), peak memory in MB as the delta
of the process's peak resident set size (``resource.getrusage`` ru_maxrss)
across the build, max depth and mean leaf depth.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

REAL = ("happy_buddha_100k", "dragon_100k", "isis_94k", "igea_100k", "stanford_bunny_69k")
GRIDS = {"procedural:grid_224x224_bumpy": 224, "procedural:grid_500x500_bumpy": 500}
BUMPS = 0.01


def _load(spec: str, models: str | None):
    from harness import procedural
    from harness.models import resolve_model

    if spec in GRIDS:
        n = GRIDS[spec]
        return procedural.grid(n, n, bumps=BUMPS)
    return resolve_model(spec, models)


def measure(spec: str, models: str | None) -> dict:
    """Build one model's hierarchy in this process; time and peak-RSS delta of the build."""
    from harness import procedural
    from harness.hierarchy import build_hierarchy, tree_summary

    build_hierarchy(procedural.grid(3, 3, bumps=BUMPS))  # compile / load numba code
    mesh = _load(spec, models)
    _ = mesh.triangles, mesh.normals  # mesh intake is not part of the build
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    tree = build_hierarchy(mesh)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    s = tree_summary(tree)
    return {
        "model": spec,
        "faces": mesh.n_faces,
        "nodes": s["nodes"],
        "seconds": seconds,
        "cpu_seconds": cpu,
        "peak_rss_delta_mb": (rss1 - rss0) / 1024.0,  # ru_maxrss is in KiB on Linux
        "max_depth": s["max_depth"],
        "mean_leaf_depth": s["mean_leaf_depth"],
    }


def _describe(row: dict) -> str:
    return (
        f"{row['model']}: {row['faces']} faces, {row['seconds']:.2f} s "
        f"({row['cpu_seconds']:.2f} s CPU), "
        f"{row['peak_rss_delta_mb']:.0f} MB, max depth {row['max_depth']}, "
        f"mean leaf depth {row['mean_leaf_depth']:.1f}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench_cluster")
    parser.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH)")
    parser.add_argument("--out", default="results/bench_cluster", help="output folder")
    args = parser.parse_args(argv)

    from experiments import common

    specs = [*common.found_models(REAL, args.models), *GRIDS]
    common.measure_each(
        specs, measure, (args.models,), _describe, Path(args.out) / "bench_cluster.csv"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
