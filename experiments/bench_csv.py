"""Benchmark of CSV output: :func:`harness.io.atomic_write_csv` against pandas' ``to_csv``.

Run ``.venv/bin/python -m experiments.bench_csv``. Takes the ``clusters.csv`` frame of
``harness exceptions`` for a bumpy procedural grid of 100,352 faces (200,703 clusters,
484 directions, no VPA, so no real model is needed), writes it three times each way,
and writes ``results/bench_csv/bench_csv.csv``: rows, columns, the median process CPU
seconds and wall seconds of each writer, their ratio, and whether the two files read
back (``pandas.read_csv``) to identical frames.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

REPEATS = 3


def _timed(write, frame: pd.DataFrame, path: Path) -> tuple[float, float]:
    """Median (CPU, wall) seconds of ``write(path, frame)`` over :data:`REPEATS` runs."""
    cpu, wall = [], []
    for _ in range(REPEATS):
        t, c = time.perf_counter(), time.process_time()
        write(path, frame)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(cpu)), float(np.median(wall))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench_csv")
    parser.add_argument("--out", default="results/bench_csv", help="output folder")
    args = parser.parse_args(argv)

    from harness import procedural
    from harness.config import config_from_dict
    from harness.io import atomic_write_csv
    from harness.pipeline import run_exceptions

    mesh = procedural.grid(224, 224, bumps=0.01)
    config = config_from_dict({"experiment": "exceptions", "vpa": {"estimator": "none"}})
    _, clusters, _ = run_exceptions(mesh, config, progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        ours, theirs = Path(tmp) / "ours.csv", Path(tmp) / "pandas.csv"
        ours_cpu, ours_wall = _timed(atomic_write_csv, clusters, ours)
        pandas_cpu, pandas_wall = _timed(lambda p, f: f.to_csv(p, index=False), clusters, theirs)
        same = pd.read_csv(ours).equals(pd.read_csv(theirs))
    row = {
        "rows": len(clusters),
        "columns": clusters.shape[1],
        "atomic_write_csv_cpu_s": ours_cpu,
        "atomic_write_csv_s": ours_wall,
        "pandas_to_csv_cpu_s": pandas_cpu,
        "pandas_to_csv_s": pandas_wall,
        "cpu_ratio": pandas_cpu / ours_cpu,
        "reads_back_identical": same,
    }
    out = Path(args.out) / "bench_csv.csv"
    atomic_write_csv(out, pd.DataFrame([row]))
    print(
        f"{row['rows']} rows x {row['columns']} columns: atomic_write_csv {ours_cpu:.2f} CPU-s, "
        f"pandas to_csv {pandas_cpu:.2f} CPU-s ({row['cpu_ratio']:.1f}x), identical: {same}"
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
