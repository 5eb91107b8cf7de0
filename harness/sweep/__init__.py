"""Parameter sweeps: a cross product of config values, run as resumable jobs.

A sweep file is an experiment config (see :mod:`harness.config`) plus two tables:

``[sweep]``
    Lists of values keyed by dotted paths: ``"hierarchy.fit" = [0.5, 1, 2]``,
    ``"params.epsilon" = [...]``, ``models = [["a"], ["b"]]`` for the top-level
    ``models``. Unquoted TOML dotted keys (``hierarchy.fit = [...]``) mean the
    same. The cross product of the lists, in file order, is the job list.
``[plot]`` (optional)
    ``x`` (a swept key), ``y`` (a summary column, or a list of them: one panel
    each), ``logx``, ``logy``, ``title``. The other swept keys become one line
    each. The plot goes into ``<out>/<sweep>/report.md``.

A job's id is a 12-hex-digit SHA-256 of its resolved config (sorted JSON of
:meth:`Config.to_dict` without ``name``, ``out`` and ``source``): the same
values give the same id whatever the order of keys or lists, and changing the
base config changes every id (old results are never mistaken for new ones).
The id hashes the config, not the code: after a code change that alters results,
run into a new ``--out`` (each job's ``env.json`` records the git commit).

Layout of ``<out>/<sweep name>/`` (``out`` is ``--out``, else the config's ``out``)::

    sweep.json              the sweep's axes and job list
    summary.csv             one row per finished job (rewritten after each job)
    report.md, <name>.png   the [plot] figure, when the sweep is complete
    jobs/<id>/config.json   resolved config (the experiment runs with
                            ``out = <out>/<sweep>/jobs`` and ``name = <id>``, so
                            its own files land in this folder)
    jobs/<id>/env.json      environment (:func:`harness.envinfo.environment`)
    jobs/<id>/*.csv         whatever the experiment writes
    jobs/<id>/done.json     written last: status ok|failed, error, seconds, summary

Summary convention: after the experiment's ``run(config)`` returns (its output
folder; if it returns a file or None, the job folder is used), the job reads the
first row of the first of :data:`SUMMARY_FILES` found there: ``summary.csv``
(any experiment may write one), else ``table4.csv`` (``exceptions``), else
``error.csv`` (``solve`` with a reference). Its numeric columns become the job's
summary (and columns of the sweep's ``summary.csv``); an experiment with none of
these files gives no summary columns. With several models per job only the first
model's row is taken: sweep ``models = [["a"], ["b"]]`` instead.

Restart: a job whose ``done.json`` says ``ok`` is skipped; any other job folder
(no ``done.json``: interrupted; or ``failed``) is cleared and run again, so
failed jobs are retried on every run. Outputs are atomic (:mod:`harness.io`),
so killing the sweep at any moment leaves only complete files.

Executors: ``local`` runs jobs in a :class:`concurrent.futures.ProcessPoolExecutor`
(forkserver context, else spawn: safe with numba and embree threads); ``dask`` submits the same
job function to a :class:`dask.distributed.Client` at ``scheduler``, or to a
``LocalCluster`` started and closed by the sweep. Dask workers must see the
same file system at the same paths (shared storage): they read the models and
the cache and write the job folders themselves, and must have ``harness``
installed. ``HARNESS_*`` environment variables of the driver are passed to every
job, with the model search path and the cache folder made absolute (model files
named by relative path in a config are relative to each worker's directory:
use model names or absolute paths). A job's result depends only on its config
(seeds are config values), not on the executor, the worker or the thread count.

Interrupts and crashes: Ctrl-C cancels pending jobs; the local executor stops
its running jobs at once (their folders are redone next time), while on Dask
the running tasks finish on their workers (``done.json`` of any job that
finished is kept). A local worker that dies (segfault, OOM kill) breaks the
pool: the jobs still pending in that run are recorded ``failed``
(``BrokenProcessPool``) and retried on the next run. On Dask a task whose
worker died is rescheduled, and ``failed`` (``KilledWorker``) after three deaths.
Do not run two drivers on one sweep folder at once.

Modules: :mod:`harness.sweep.spec` parses the file and expands the jobs;
:mod:`harness.sweep.jobs` runs one job in its folder; :mod:`harness.sweep.executors`
runs them on a process pool or Dask; :mod:`harness.sweep.report` writes the summary
and the report (its figure: :func:`harness.plots.plot_sweep`); this module is the
driver, :func:`run_sweep`.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import HarnessError
from harness.executor import EXECUTORS
from harness.io import atomic_write_csv, atomic_write_json
from harness.sweep.executors import check_reachable, dask_client, run_dask, run_local
from harness.sweep.jobs import job_environment, payload, read_done, read_job_summary
from harness.sweep.report import summary_frame, write_report
from harness.sweep.spec import (
    Job,
    PlotSpec,
    Sweep,
    expand,
    job_id,
    load_sweep,
    registering_modules,
    sweep_from_dict,
    sweep_root,
)

__all__ = [
    "Job",
    "PlotSpec",
    "Sweep",
    "SweepResult",
    "dask_client",
    "expand",
    "job_environment",
    "job_id",
    "load_sweep",
    "read_done",
    "read_job_summary",
    "registering_modules",
    "run_sweep",
    "sweep_from_dict",
    "sweep_root",
    "write_report",
]

log = logging.getLogger(__name__)


@dataclass
class SweepResult:
    """What :func:`run_sweep` did: job counts and the files written."""

    root: Path
    total: int
    skipped: int = 0
    ok: int = 0
    failed: int = 0
    summary: Path | None = None
    report: Path | None = None
    failures: dict[str, str] = field(default_factory=dict)


def _remove_stale_temps(root: Path) -> None:
    """Temporary files (harness.io names them ``.<target>.*``) a killed sweep left in ``root``."""
    for tmp in root.glob(".*"):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)


def _check_arguments(executor: str, workers: int, scheduler: str | None) -> None:
    if executor not in EXECUTORS:
        raise HarnessError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    if scheduler and executor != "dask":
        raise HarnessError("--scheduler needs --executor dask")
    if workers < 1:
        raise HarnessError(f"--jobs {workers}: must be at least 1")


def _check_root(sweep: Sweep, root: Path) -> None:
    """Refuse a sweep folder that is, or lies under, a file (before anything is written)."""
    if root.exists() and not root.is_dir():
        raise HarnessError(f"{sweep.source}: sweep folder {root} is a file")
    blocking = next((p for p in root.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise HarnessError(f"{sweep.source}: sweep folder {root}: {blocking} is a file")


def _finished(root: Path, job: Job) -> dict[str, Any] | None:
    """The ``done.json`` of ``job`` if it finished ok (it is skipped), else None."""
    d = read_done(root / "jobs" / job.id, job.id)
    return d if d is not None and d["status"] == "ok" else None


def run_sweep(
    sweep: Sweep,
    out: str | Path | None = None,
    executor: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    imports: Sequence[str] = (),
    on_progress: Callable[[dict[str, Any]], None] | None = None,
) -> SweepResult:
    """Run every job of ``sweep`` not yet finished; see the module docstring.

    Parameters
    ----------
    sweep : the parsed sweep file.
    out : results folder (default: the config's ``out``); the sweep writes ``<out>/<name>``.
    executor : ``local`` or ``dask``.
    workers : worker processes (local pool size, or the Dask ``LocalCluster`` size
        when ``scheduler`` is None; ignored for an existing cluster).
    scheduler : address of a running Dask scheduler (``tcp://host:8786``).
    imports : modules every worker imports before running a job.
    on_progress : called with each finished job's ``done.json`` content.

    Returns
    -------
    SweepResult

    Raises
    ------
    HarnessError
        For bad arguments or configs, before any job starts.
    KeyboardInterrupt
        After pending jobs are cancelled, running ones stopped and ``summary.csv``
        written for the finished ones.
    """
    _check_arguments(executor, workers, scheduler)
    for module in imports:
        importlib.import_module(module)
    jobs = expand(sweep)
    root = sweep_root(sweep, out)
    _check_root(sweep, root)
    if scheduler:
        check_reachable(scheduler)
    root.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(root)
    atomic_write_json(
        root / "sweep.json",
        {
            "source": sweep.source,
            "experiment": sweep.experiment,
            "axes": sweep.axes,
            "jobs": [{"id": j.id, "params": j.params} for j in jobs],
        },
    )
    result = SweepResult(root=root, total=len(jobs), summary=root / "summary.csv")
    done = {j.id: d for j in jobs if (d := _finished(root, j)) is not None}
    todo = [payload(j, root, imports) for j in jobs if j.id not in done]
    result.skipped = len(done)
    log.info("%s: %d jobs, %d finished, %d to run", sweep.name, len(jobs), len(done), len(todo))

    def write_summary() -> None:
        atomic_write_csv(root / "summary.csv", summary_frame(jobs, done))

    def on_done(job: dict[str, Any], d: dict[str, Any]) -> None:
        done[job["id"]] = d
        write_summary()
        if on_progress is not None:
            on_progress(d)

    write_summary()
    try:
        if todo and executor == "local":
            run_local(todo, workers, on_done, imports)
        elif todo:
            run_dask(todo, workers, scheduler, on_done)
    finally:
        # After an interrupt, jobs may have written done.json before the driver heard of it.
        for p in todo:
            if p["id"] not in done and (d := read_done(p["folder"], p["id"])) is not None:
                done[p["id"]] = d
        write_summary()
    result.failures = {jid: d.get("error", "") for jid, d in done.items() if d["status"] != "ok"}
    result.failed = len(result.failures)
    result.ok = len(done) - result.failed
    if sweep.plot is not None:
        result.report = write_report(sweep, root)
    return result
