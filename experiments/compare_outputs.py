"""Compare two results trees CSV by CSV: byte-identical, or which columns differ and by how much.

    python -m experiments.compare_outputs OLD NEW [--out FILE.csv] [--timing REGEX]

For every ``*.csv`` under either folder (matched by relative path): ``identical`` when
the bytes are equal; otherwise one row per column that differs, with the largest
absolute and relative difference of its numbers (or the count of differing values of a
text column), and the columns or rows only one side has. Columns whose name matches
``--timing`` (seconds, CPU, memory) are measurements of the run, not results: they are
reported as ``timing`` and do not count as a difference. Exit code 1 when any result
differs, so ``make``-style checks can use it. Used to show that a refactor changes no
result (README, Design: "Refactors are checked against the outputs").
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd

TIMING = r"(second|_s$|^s$|cpu|wall|time|rss|_mb$|steal|cores|elapsed)"
"""Column names that hold measurements of the run rather than results."""


def _column_rows(name: str, a: pd.Series, b: pd.Series, timing: re.Pattern) -> list[dict]:
    if timing.search(name):
        return [{"column": name, "status": "timing"}]
    if a.equals(b):
        return []
    num_a = pd.to_numeric(a, errors="coerce")
    num_b = pd.to_numeric(b, errors="coerce")
    numeric = num_a.notna().sum() == a.notna().sum() and num_b.notna().sum() == b.notna().sum()
    if numeric and a.notna().any():
        x, y = num_a.to_numpy(np.float64), num_b.to_numpy(np.float64)
        both_nan = np.isnan(x) & np.isnan(y)
        d = np.where(both_nan, 0.0, np.abs(x - y))
        rel = d / np.maximum(np.maximum(np.abs(x), np.abs(y)), 1e-300)
        if not (d > 0).any() and not np.isnan(d).any():
            return []
        return [
            {
                "column": name,
                "status": "differs",
                "n_differ": int(((d > 0) | np.isnan(d)).sum()),
                "max_abs": float(np.nanmax(d)),
                "max_rel": float(np.nanmax(rel)),
            }
        ]
    n = int((a.astype(str) != b.astype(str)).sum())
    return [{"column": name, "status": "differs", "n_differ": n}]


def compare_csv(old: Path, new: Path, timing: str = TIMING) -> list[dict]:
    """Rows describing how ``new`` differs from ``old`` (``[{"status": "identical"}]`` if
    the bytes are equal)."""
    if old.read_bytes() == new.read_bytes():
        return [{"status": "identical"}]
    a, b = pd.read_csv(old), pd.read_csv(new)
    rows = [{"column": c, "status": "only old"} for c in a.columns if c not in b.columns]
    rows += [{"column": c, "status": "only new"} for c in b.columns if c not in a.columns]
    if len(a) != len(b):
        rows.append({"status": f"rows {len(a)} -> {len(b)}"})
        return rows
    pat = re.compile(timing, re.I)
    for c in (c for c in a.columns if c in b.columns):
        rows += _column_rows(c, a[c], b[c], pat)
    if all(r["status"] == "timing" for r in rows):
        rows.insert(0, {"status": "same but timing"})
    return rows


def compare_trees(old: Path, new: Path, timing: str = TIMING) -> pd.DataFrame:
    """One frame over every CSV under ``old`` or ``new`` (columns ``file``, ``column``,
    ``status``, ``n_differ``, ``max_abs``, ``max_rel``)."""
    files = sorted(
        {p.relative_to(old) for p in old.rglob("*.csv")}
        | {p.relative_to(new) for p in new.rglob("*.csv")}
    )
    rows = []
    for rel in files:
        a, b = old / rel, new / rel
        if not a.is_file() or not b.is_file():
            rows.append({"file": str(rel), "status": "only new" if b.is_file() else "only old"})
            continue
        rows += [{"file": str(rel), **r} for r in compare_csv(a, b, timing)]
    cols = ["file", "column", "status", "n_differ", "max_abs", "max_rel"]
    return pd.DataFrame(rows, columns=cols).astype({"n_differ": "Int64"})


def differs(frame: pd.DataFrame) -> bool:
    """True when a result (not a timing column) differs or a file or column is missing."""
    settled = ("identical", "same but timing", "timing")
    return bool((~frame["status"].isin(settled)).any())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.compare_outputs", description=__doc__)
    ap.add_argument("old", type=Path, help="results folder of the baseline")
    ap.add_argument("new", type=Path, help="results folder to check")
    ap.add_argument("--out", type=Path, help="also write the comparison to this CSV")
    ap.add_argument("--timing", default=TIMING, help="regex of timing column names")
    args = ap.parse_args(argv)
    for p in (args.old, args.new):
        if not p.is_dir():
            print(f"compare_outputs: {p}: not a folder", file=sys.stderr)
            return 2
    frame = compare_trees(args.old, args.new, args.timing)
    with pd.option_context("display.width", 200, "display.max_rows", None):
        print(frame.to_string(index=False, na_rep="", float_format="{:.3g}".format))
    if args.out:
        from harness.io import atomic_write_csv

        atomic_write_csv(args.out, frame)
    return 1 if differs(frame) else 0


if __name__ == "__main__":
    raise SystemExit(main())
