"""Benchmark of the Table 4 pipeline stages on the real ~100k-face models.

Run ``.venv/bin/python -m experiments.bench_pipeline [--models PATH]``. For
every real model found on the model search path, in a fresh process (numba
compilation excluded by a warm-up on the procedural teacup first), times:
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
included, so it is an upper bound on the pipeline's own peak. Writes
``results/bench_pipeline/bench_pipeline.csv``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import resource
import sys
import time
from pathlib import Path

import pandas as pd

REAL = ("happy_buddha_100k", "dragon_100k", "isis_94k", "igea_100k")


def _blocks(mesh, tree, dirs, block, with_vpa):
    """Yield (slice, vpa or None, seconds spent producing it) per block of directions."""
    if not with_vpa:
        for i in range(0, len(dirs), block):
            yield slice(i, min(i + block, len(dirs))), None, 0.0
        return
    from harness.vpa import vpa_blocks

    t = time.perf_counter()
    for sl, vpa, _, _ in vpa_blocks(mesh, tree, dirs, block=block):
        yield sl, vpa, time.perf_counter() - t
        t = time.perf_counter()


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
        t0 = time.perf_counter()
        tree = build_hierarchy(mesh)
        t1 = time.perf_counter()
        attrs = compute_attributes(mesh, tree)
        t2 = time.perf_counter()
        fused = ExceptionStats(attrs.A, attrs.n_faces, len(dirs))
        public = ExceptionStats(attrs.A, attrs.n_faces, len(dirs))
        t_vpa = t_fused = t_public = 0.0
        t = time.perf_counter()
        packed = pack(attrs)
        t_fused += time.perf_counter() - t
        for sl, vpa, seconds in _blocks(mesh, tree, dirs, block, with_vpa):
            t_vpa += seconds
            t = time.perf_counter()
            fused.add_estimators(sl.start, packed, dirs[sl], vpa)
            t_fused += time.perf_counter() - t
            t = time.perf_counter()
            arrays = {name: f(attrs, dirs[sl]) for name, f in ESTIMATORS.items()}
            if vpa is not None:
                arrays["vpa"] = vpa
            public.add(sl.start, arrays)
            del arrays
            t_public += time.perf_counter() - t
        same = (
            fused.summary() == public.summary()
            and fused.clusters().equals(public.clusters())
            and fused.bounds().equals(public.bounds())
        )
        return tree, (t1 - t0, t2 - t1, t_vpa, t_fused, t_public), same

    stages(procedural.teacup(), sphere_directions(16, "fibonacci"))  # compile / load numba code
    dirs = sphere_directions(directions)
    t0 = time.perf_counter()
    mesh = resolve_model(spec, models)
    _ = mesh.triangles, mesh.normals, mesh.area_normals, mesh.areas
    load = time.perf_counter() - t0
    tree, (hier, attr, vpa, est, est_public), same = stages(mesh, dirs)
    return {
        "model": spec,
        "faces": mesh.n_faces,
        "clusters": tree.n_nodes,
        "max_depth": int(tree.depth.max()),
        "directions": len(dirs),
        "block": block,
        "load_s": load,
        "hierarchy_s": hier,
        "attributes_s": attr,
        "estimators_stats_s": est,
        "vpa_s": vpa if with_vpa else float("nan"),
        "total_s": load + hier + attr + est + (vpa if with_vpa else 0.0),
        "estimators_stats_public_s": est_public,
        "fused_equals_public": same,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "threads": int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1)),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench_pipeline")
    parser.add_argument("--models", help="model search path (default: $HARNESS_MODEL_PATH)")
    parser.add_argument("--out", default="results/bench_pipeline", help="output folder")
    parser.add_argument("--directions", type=int, default=484, help="square count (stratified)")
    parser.add_argument("--block", type=int, default=32, help="directions per block")
    parser.add_argument("--no-vpa", action="store_true", help="skip the ray-traced VPA stage")
    args = parser.parse_args(argv)

    from harness.io import atomic_write_csv
    from harness.models import find_model

    specs = [m for m in REAL if find_model(m, args.models) is not None]
    missing = [m for m in REAL if m not in specs]
    if missing:
        print(f"not found on the model search path (skipped): {', '.join(missing)}")
    ctx = multiprocessing.get_context("spawn")
    rows = []
    for spec in specs:
        with ctx.Pool(1) as pool:  # a fresh process per model: peak RSS is per model
            row = pool.apply(
                measure, (spec, args.models, args.directions, args.block, not args.no_vpa)
            )
        rows.append(row)
        print(
            f"{row['model']}: load {row['load_s']:.2f} s, hierarchy {row['hierarchy_s']:.2f} s, "
            f"attributes {row['attributes_s']:.2f} s, estimators+stats "
            f"{row['estimators_stats_s']:.2f} s (public arrays "
            f"{row['estimators_stats_public_s']:.2f} s, identical: {row['fused_equals_public']}), "
            f"vpa {row['vpa_s']:.2f} s, total "
            f"{row['total_s']:.2f} s, peak RSS {row['peak_rss_mb']:.0f} MB",
            flush=True,
        )
    out = Path(args.out) / "bench_pipeline.csv"
    atomic_write_csv(out, pd.DataFrame(rows))
    print(f"wrote {out} ({os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
