"""Whole-run determinism: the Table 4 CSVs do not depend on the run or the thread counts."""

from __future__ import annotations

import numba
import pandas as pd

from harness.cli import main


def _run(out, threads: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    previous = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        rc = main(
            ["exceptions", "procedural:teacup", "--directions", "64", "--threads", str(threads),
             "--estimator", "stratified", "--samples", "4", "--block", "13", "--out", str(out)]
        )  # fmt: skip
    finally:
        numba.set_num_threads(previous)
    assert rc == 0
    table = pd.read_csv(out / "table4.csv").drop(columns=["seconds", "hierarchy_cached"])
    return table, pd.read_csv(out / "clusters.csv")


def test_two_runs_and_one_or_two_threads_give_identical_csvs(tmp_path):
    if numba.config.NUMBA_NUM_THREADS < 2:
        raise AssertionError("numba must be able to use two threads for this test")
    a = _run(tmp_path / "a", threads=2)
    b = _run(tmp_path / "b", threads=2)
    c = _run(tmp_path / "c", threads=1)
    assert a[0]["rays"].iloc[0] > 0
    for x, y in [(a, b), (a, c)]:
        pd.testing.assert_frame_equal(x[0], y[0], check_exact=True)
        pd.testing.assert_frame_equal(x[1], y[1], check_exact=True)
