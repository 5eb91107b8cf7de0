"""Benchmark of the Table 4 pipeline stages on the real ~100k-face models.

Run ``.venv/bin/python -m experiments.bench_pipeline [--models PATH]``. For
every real model found on the model search path, in a fresh process (numba
compilation and the first import of trimesh excluded by a warm-up first), times:
``load`` (read + normalise the mesh, face geometry), ``hierarchy`` (uncached
:func:`~harness.hierarchy.build_hierarchy`), ``attributes``, ``estimators_stats``
(every estimator and the bound-check statistics over all directions with the
fused kernel, :meth:`~harness.stats.ExceptionStats.add_estimators`, VPA
comparison included), ``vpa`` (the centroid VPA of every direction,
:func:`~harness.vpa.vpa_blocks`) and ``total`` (their sum). Beside them,
``estimators_stats_public``: the same statistics from the materialised (C, d)
estimator arrays fed to :meth:`~harness.stats.ExceptionStats.add` (the path
the pipeline took before the fused kernel; still its path with ``--areas``),
measured in the same process on the same VPA blocks (block by block, as the
pipeline runs), and whether both give identical statistics. ``peak_rss_mb`` is
the process's peak resident set size (``resource.getrusage`` ``ru_maxrss``,
KiB on Linux) at the end: Python, numpy, numba, the model, the ray scene and
the public path's six transient (C, block) arrays (~300 MB at 200k clusters)
included, so it is an upper bound on the pipeline's own peak. ``*_cpu_s`` are the
process's CPU seconds per stage (``total_cpu_s``: all counted stages),
``cores_used`` is ``total_cpu_s / total_s`` (at most 2 here), and ``steal_pct`` the share of
the machine's CPU time the hypervisor took for other guests during the model's run
(``/proc/stat``): on a shared virtual machine the wall times vary with it. Writes
``results/bench_pipeline/bench_pipeline.csv``.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

REAL = ("happy_buddha_100k", "dragon_100k", "isis_94k", "igea_100k")


def _clock() -> np.ndarray:
    """Wall and process CPU seconds, as a (2,) array (differences add up stage by stage)."""
    return np.array([time.perf_counter(), time.process_time()])


def _steal_jiffies() -> np.ndarray:
    """Busy and steal jiffies of all CPUs from ``/proc/stat`` (zeros where it is missing)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError, IndexError):
        return np.zeros(2)
    return np.array([v[0] + v[1] + v[2] + v[5] + v[6], v[7]], float)


def _blocks(mesh, tree, dirs, block, with_vpa):
    """Yield (slice, vpa or None, (wall, CPU) seconds spent producing it) per block."""
    if not with_vpa:
        for i in range(0, len(dirs), block):
            yield slice(i, min(i + block, len(dirs))), None, np.zeros(2)
        return
    from harness.vpa import vpa_blocks

    t = _clock()
    for sl, vpa, _, _ in vpa_blocks(mesh, tree, dirs, block=block):
        yield sl, vpa, _clock() - t
        t = _clock()


def measure(spec: str, models: str | None, directions: int, block: int, with_vpa: bool) -> dict:
    """All stages of one model in this process (after a warm-up); seconds per stage."""
    from harness import procedural
    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.estimators import ESTIMATORS, pack
    from harness.hierarchy import build_hierarchy
    from harness.models import resolve_model
    from harness.stats import ExceptionStats

    def stages(mesh, dirs):
        t0 = _clock()
        tree = build_hierarchy(mesh)
        t1 = _clock()
        attrs = compute_attributes(mesh, tree)
        t2 = _clock()
        fused = ExceptionStats(attrs.A, attrs.n_faces, len(dirs))
        public = ExceptionStats(attrs.A, attrs.n_faces, len(dirs))
        t_vpa, t_fused, t_public = np.zeros(2), np.zeros(2), np.zeros(2)
        t = _clock()
        packed = pack(attrs)
        t_fused += _clock() - t
        for sl, vpa, seconds in _blocks(mesh, tree, dirs, block, with_vpa):
            t_vpa += seconds
            t = _clock()
            fused.add_estimators(sl.start, packed, dirs[sl], vpa)
            t_fused += _clock() - t
            t = _clock()
            arrays = {name: f(attrs, dirs[sl]) for name, f in ESTIMATORS.items()}
            if vpa is not None:
                arrays["vpa"] = vpa
            public.add(sl.start, arrays)
            del arrays
            t_public += _clock() - t
        same = (
            fused.summary() == public.summary()
            and fused.clusters().equals(public.clusters())
            and fused.bounds().equals(public.bounds())
        )
        return tree, (t1 - t0, t2 - t1, t_vpa, t_fused, t_public), same

    stages(procedural.teacup(), sphere_directions(16, "fibonacci"))  # compile / load numba code
    import trimesh  # noqa: F401  (the mesh reader's first import, ~1 s, is per process)

    dirs = sphere_directions(directions)
    jiffies = _steal_jiffies()
    t0 = _clock()
    mesh = resolve_model(spec, models)
    _ = mesh.triangles, mesh.normals, mesh.area_normals, mesh.areas
    load = _clock() - t0
    tree, (hier, attr, vpa, est, est_public), same = stages(mesh, dirs)
    busy, steal = _steal_jiffies() - jiffies
    if not with_vpa:
        vpa = np.full(2, np.nan)
    total = load + hier + attr + est + np.nan_to_num(vpa)
    return {
        "model": spec,
        "faces": mesh.n_faces,
        "clusters": tree.n_nodes,
        "max_depth": int(tree.depth.max()),
        "directions": len(dirs),
        "block": block,
        "load_s": load[0],
        "hierarchy_s": hier[0],
        "attributes_s": attr[0],
        "estimators_stats_s": est[0],
        "vpa_s": vpa[0],
        "total_s": total[0],
        "vpa_cpu_s": vpa[1],
        "total_cpu_s": total[1],
        "cores_used": total[1] / total[0],
        "steal_pct": 100.0 * steal / (busy + steal) if busy + steal > 0 else float("nan"),
        "estimators_stats_public_s": est_public[0],
        "hierarchy_cpu_s": hier[1],
        "attributes_cpu_s": attr[1],
        "estimators_stats_cpu_s": est[1],
        "estimators_stats_public_cpu_s": est_public[1],
        "fused_equals_public": same,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "threads": int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1)),
    }


def _describe(row: dict) -> str:
    return (
        f"{row['model']}: load {row['load_s']:.2f} s, hierarchy {row['hierarchy_s']:.2f} s, "
        f"attributes {row['attributes_s']:.2f} s, estimators+stats "
        f"{row['estimators_stats_s']:.2f} s (public arrays "
        f"{row['estimators_stats_public_s']:.2f} s, identical: {row['fused_equals_public']}), "
        f"vpa {row['vpa_s']:.2f} s, total {row['total_s']:.2f} s "
        f"({row['total_cpu_s']:.1f} CPU-s, {row['cores_used']:.2f} cores, "
        f"{row['steal_pct']:.0f}% of CPU time stolen), peak RSS {row['peak_rss_mb']:.0f} MB"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench_pipeline")
    parser.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH)")
    parser.add_argument("--out", default="results/bench_pipeline", help="output folder")
    parser.add_argument("--directions", type=int, default=484, help="square count (stratified)")
    parser.add_argument("--block", type=int, default=32, help="directions per block")
    parser.add_argument("--no-vpa", action="store_true", help="skip the ray-traced VPA stage")
    args = parser.parse_args(argv)

    from experiments import common

    common.measure_each(
        common.found_models(REAL, args.models), measure,
        (args.models, args.directions, args.block, not args.no_vpa), _describe,
        Path(args.out) / "bench_pipeline.csv",
    )  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
