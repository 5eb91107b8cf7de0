"""A sweep's tidy ``summary.csv`` (one row per finished job) and its ``report.md`` with the
``[plot]`` figure (:func:`harness.plots.plot_sweep`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from harness.errors import HarnessError
from harness.sweep.spec import Job, Sweep, expand

#: Columns of the sweep's summary.csv besides the swept keys and the jobs' summaries.
STATUS_COLUMNS = ("status", "error", "seconds")


def _cell(value: Any) -> Any:
    """A swept value as a CSV cell: lists (e.g. ``models``) joined by commas."""
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value)
    return value


def summary_frame(jobs: Sequence[Job], done: dict[str, dict[str, Any]]) -> pd.DataFrame:
    """One tidy row per finished job, in job order.

    Columns: ``job_id``, each swept key, ``status``, ``error``, ``seconds``,
    then the jobs' summary columns in the experiment's order (a name that clashes gets a
    ``result_`` prefix; timing columns like ``result_seconds`` vary from run to run).
    """
    keys = list(jobs[0].params) if jobs else []
    rows = []
    for job in jobs:
        d = done.get(job.id)
        if d is None:
            continue
        row: dict[str, Any] = {"job_id": job.id}
        row.update({k: _cell(job.params[k]) for k in keys})
        row.update(status=d["status"], error=d.get("error", ""), seconds=d.get("seconds"))
        summary = d.get("summary", {})
        for col in d.get("summary_columns", sorted(summary)):
            row[col if col not in row else f"result_{col}"] = summary[col]
        rows.append(row)
    if not rows:
        return pd.DataFrame(columns=["job_id", *keys, *STATUS_COLUMNS])
    return pd.DataFrame(rows)


def write_report(sweep: Sweep, root: str | Path) -> Path:
    """``report.md`` (summary table and the ``[plot]`` figure) from ``root/summary.csv``."""
    from harness.plots import plot_sweep
    from harness.report import Report

    root = Path(root)
    path = root / "summary.csv"
    if not path.is_file():
        raise HarnessError(f"{path}: no sweep summary yet (run the sweep first)")
    frame = pd.read_csv(path, keep_default_na=False, na_values=[""])
    report = Report(root, sweep.plot.title if sweep.plot and sweep.plot.title else sweep.name)
    n_ok = int((frame["status"] == "ok").sum()) if len(frame) else 0
    total = len(expand(sweep))
    report.text(
        f"Sweep `{sweep.source}` (experiment `{sweep.experiment}`): {len(frame)} of {total} "
        f"jobs finished, {n_ok} ok, {len(frame) - n_ok} failed. "
        f"Swept: {', '.join(f'`{k}`' for k in sweep.axes) or 'nothing'}. "
        "Per-job folders: `jobs/<job_id>/`; all rows: [summary.csv](summary.csv)."
    )
    if sweep.plot is not None and n_ok:
        spec = sweep.plot
        group = [k for k in sweep.axes if k != spec.x]
        fig = plot_sweep(frame, spec.x, spec.y, group, spec.logx, spec.logy, spec.title)
        stem = f"{sweep.name}_{'_'.join(spec.y)}_vs_{spec.x}".replace(".", "_")
        report.figure(fig, stem, f"{', '.join(spec.y)} against {spec.x}")
    shown = ["job_id", *sweep.axes, "status"]
    if sweep.plot is not None:
        shown += [c for c in sweep.plot.y if c in frame.columns]
    shown += ["seconds", "error"]
    report.table(frame[[c for c in dict.fromkeys(shown) if c in frame.columns]], "Jobs")
    return report.write()
