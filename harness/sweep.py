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
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib
import itertools
import json
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import as_completed as futures_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.config import EXPERIMENTS, SECTIONS, build_section, config_from_dict, read_toml
from harness.errors import HarnessError
from harness.io import atomic_write_csv, atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)

#: Files tried, in order, for a job's scalar summary (first row, numeric columns).
SUMMARY_FILES = ("summary.csv", "table4.csv", "error.csv")
#: Top-level config keys that may be swept (sections and params use dotted keys).
TOP_LEVEL_SWEEPABLE = ("models",)
EXECUTORS = ("local", "dask")
#: Columns of the sweep's summary.csv besides the swept keys and the jobs' summaries.
STATUS_COLUMNS = ("status", "error", "seconds")


@dataclass(frozen=True)
class PlotSpec:
    """The ``[plot]`` table: ``y`` column(s) against swept key ``x``."""

    x: str
    y: tuple[str, ...]
    logx: bool = False
    logy: bool = False
    title: str = ""


@dataclass(frozen=True)
class Job:
    """One point of the cross product.

    Attributes
    ----------
    id : str
        Short hash of the resolved config.
    params : dict
        Swept key -> value of this job.
    config : dict
        The raw config (base with the swept values set), valid for
        :func:`harness.config.config_from_dict`.
    """

    id: str
    params: dict[str, Any]
    config: dict[str, Any]


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: base config, axes (swept key -> values) and plot spec."""

    name: str
    source: str
    experiment: str
    out: str
    base: dict[str, Any]
    axes: dict[str, list[Any]]
    plot: PlotSpec | None = None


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


def valid_sweep_keys(experiment: str) -> list[str]:
    """Every key a ``[sweep]`` table may hold for experiment kind ``experiment``."""
    keys = list(TOP_LEVEL_SWEEPABLE)
    for section, cls in SECTIONS.items():
        keys += [f"{section}.{f.name}" for f in dataclasses.fields(cls)]
    params_cls, _ = EXPERIMENTS[experiment]
    if dataclasses.is_dataclass(params_cls):
        keys += [f"params.{f.name}" for f in dataclasses.fields(params_cls)]
    return keys


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def sweep_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Sweep:
    """Validate a parsed sweep document (base config + ``[sweep]`` + ``[plot]``).

    Raises
    ------
    HarnessError
        For an invalid base config, a swept key that is not a config field
        (naming the valid ones), a swept value that is not a non-empty list,
        or a bad ``[plot]`` table.
    """
    raw = dict(raw)
    axes_raw = raw.pop("sweep", {})
    plot_raw = raw.pop("plot", None)
    if not isinstance(axes_raw, dict):
        raise HarnessError(f"{source}: [sweep] must be a table of lists")
    base_cfg = config_from_dict(raw, source)
    valid = valid_sweep_keys(base_cfg.experiment)
    axes = _flatten(axes_raw)
    for key, values in axes.items():
        if key not in valid:
            raise HarnessError(
                f"{source} [sweep]: unknown key {key!r} (valid keys: {', '.join(valid)})"
            )
        if not isinstance(values, list) or not values:
            raise HarnessError(
                f"{source} [sweep]: {key} must be a non-empty list of values, got {values!r}"
            )
    plot = None
    if plot_raw is not None:
        if not isinstance(plot_raw, dict):
            raise HarnessError(f"{source} [plot]: must be a table")
        plot_raw = dict(plot_raw)
        if isinstance(plot_raw.get("y"), str):
            plot_raw["y"] = [plot_raw["y"]]
        for required in ("x", "y"):
            if required not in plot_raw:
                raise HarnessError(f"{source} [plot]: missing {required!r}")
        plot = build_section(PlotSpec, plot_raw, f"{source} [plot]")
        if plot.x not in axes:
            raise HarnessError(
                f"{source} [plot]: x = {plot.x!r} is not a swept key "
                f"(swept: {', '.join(axes) or 'none'})"
            )
        if not plot.y:
            raise HarnessError(f"{source} [plot]: y must name at least one summary column")
    return Sweep(
        name=base_cfg.name,
        source=source,
        experiment=base_cfg.experiment,
        out=base_cfg.out,
        base=raw,
        axes=axes,
        plot=plot,
    )


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (see the module docstring)."""
    return sweep_from_dict(read_toml(path), str(path))


def registering_modules(plugins: Sequence[str] = ()) -> list[str]:
    """Import ``plugins`` (modules that register extra experiment kinds) and return them.

    The list is :func:`run_sweep`'s ``imports``: every worker imports them too.
    Installed kinds need no import: workers find them by entry point
    (:data:`harness.config.ENTRY_POINT_GROUP`).
    """
    for module in plugins:
        importlib.import_module(module)
    return list(plugins)


def job_id(config: Any) -> str:
    """12-hex-digit SHA-256 of a validated :class:`Config`, ignoring name, out and source."""
    ident = {k: v for k, v in config.to_dict().items() if k not in ("name", "out", "source")}
    text = json.dumps(ident, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _set_dotted(raw: dict[str, Any], key: str, value: Any) -> None:
    head, _, tail = key.partition(".")
    if not tail:
        raw[head] = copy.deepcopy(value)
        return
    section = raw.get(head)
    raw[head] = section = dict(section) if isinstance(section, dict) else {}
    section[tail] = copy.deepcopy(value)


def expand(sweep: Sweep) -> list[Job]:
    """The jobs of ``sweep`` in cross-product order, every config validated.

    Raises
    ------
    HarnessError
        If a job's config is invalid (the message names the job's values) or two
        jobs resolve to the same config.
    """
    keys = list(sweep.axes)
    jobs: list[Job] = []
    seen: dict[str, dict[str, Any]] = {}
    for combo in itertools.product(*(sweep.axes[k] for k in keys)):
        params = dict(zip(keys, combo, strict=True))
        raw = copy.deepcopy(sweep.base)
        for key, value in params.items():
            _set_dotted(raw, key, value)
        where = f"{sweep.source} [sweep job {json.dumps(params, default=str)}]"
        cfg = config_from_dict(raw, where)
        jid = job_id(cfg)
        if jid in seen:
            raise HarnessError(
                f"{sweep.source} [sweep]: jobs {json.dumps(seen[jid], default=str)} and "
                f"{json.dumps(params, default=str)} have the same config (repeated value?)"
            )
        seen[jid] = params
        jobs.append(Job(jid, params, raw))
    return jobs


def sweep_root(sweep: Sweep, out: str | Path | None = None) -> Path:
    """``<out>/<sweep name>`` as an absolute path (``out`` defaults to the config's)."""
    return (Path(out if out is not None else sweep.out) / sweep.name).resolve()


def payload(job: Job, root: Path, imports: Sequence[str] = ()) -> dict[str, Any]:
    """The picklable, JSON-able input of :func:`run_job` for ``job`` under sweep folder ``root``.

    ``imports`` are modules the worker imports first (they register experiment kinds).
    """
    jobs_dir = root / "jobs"
    config = {**copy.deepcopy(job.config), "out": str(jobs_dir), "name": job.id}
    return {
        "id": job.id,
        "folder": str(jobs_dir / job.id),
        "params": job.params,
        "config": config,
        "imports": list(imports),
        "env": job_environment(),
    }


def job_environment() -> dict[str, str]:
    """The driver's ``HARNESS_*`` variables for the jobs, with the model search path and
    the cache root made absolute (a worker's working directory may differ)."""
    from harness.cache import cache_root
    from harness.models import search_path

    env = {k: v for k, v in os.environ.items() if k.startswith("HARNESS_")}
    env["HARNESS_MODEL_PATH"] = os.pathsep.join(str(p.resolve()) for p in search_path())
    env["HARNESS_CACHE_DIR"] = str(cache_root().resolve())
    return env


def read_done(folder: str | Path, jid: str) -> dict[str, Any] | None:
    """The ``done.json`` of job ``jid`` in ``folder``, or None if absent or not valid."""
    path = Path(folder) / "done.json"
    try:
        done = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(done, dict) or done.get("job_id") != jid:
        return None
    if done.get("status") not in ("ok", "failed"):
        return None
    return done


def read_job_summary(out_dir: str | Path) -> dict[str, float | int]:
    """Numeric columns of the first row of the first of :data:`SUMMARY_FILES` in ``out_dir``."""
    for name in SUMMARY_FILES:
        path = Path(out_dir) / name
        if path.is_file():
            frame = pd.read_csv(path)
            if frame.empty:
                return {}
            if len(frame) > 1:
                log.info("%s has %d rows; the sweep summary takes the first", path, len(frame))
            row = frame.iloc[0]
            out: dict[str, float | int] = {}
            for col in frame.columns:
                if pd.api.types.is_bool_dtype(frame[col]):
                    continue
                if pd.api.types.is_integer_dtype(frame[col]):
                    out[str(col)] = int(row[col])
                elif pd.api.types.is_float_dtype(frame[col]):
                    out[str(col)] = float(row[col])
            return out
    return {}


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}"
    return " ".join(text.split())[:500]


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run one job (a :func:`payload` dict) in its folder; return its ``done.json`` content.

    Pure apart from its folder: the folder is cleared first, then gets
    ``config.json``, ``env.json``, the experiment's files, ``error.txt`` (the
    traceback, if the experiment raised) and ``done.json`` last. An exception
    from the experiment is recorded as status ``failed``, never raised.
    """
    from harness.envinfo import environment

    os.environ.update(job["env"])
    for module in job["imports"]:
        importlib.import_module(module)
    folder = Path(job["folder"])
    if folder.name != job["id"]:
        raise HarnessError(f"{folder}: job folder is not named after job {job['id']}")
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    done: dict[str, Any] = {
        "job_id": job["id"],
        "params": job["params"],
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "started": time.time(),
    }
    t0 = time.perf_counter()
    try:
        cfg = config_from_dict(job["config"], f"job {job['id']}")
        atomic_write_json(folder / "config.json", cfg.to_dict())
        atomic_write_json(folder / "env.json", environment())
        _, run = EXPERIMENTS[cfg.experiment]
        out = run(cfg)
        out_dir = Path(out) if out is not None and Path(out).is_dir() else folder
        summary = read_job_summary(out_dir)
        done.update(status="ok", error="", summary=summary, summary_columns=list(summary))
    except Exception as exc:
        log.info("job %s failed: %s", job["id"], _one_line(exc))
        atomic_write_text(folder / "error.txt", traceback.format_exc())
        done.update(status="failed", error=_one_line(exc), summary={}, summary_columns=[])
    done["seconds"] = time.perf_counter() - t0
    done["finished"] = time.time()
    atomic_write_json(folder / "done.json", done)
    return json.loads(json.dumps(done, default=str))  # as read back from done.json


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


def _ignore_sigint() -> None:
    """Worker initializer: Ctrl-C is the driver's to handle (it stops the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while processes are started (a no-op outside the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


OnDone = Callable[[dict[str, Any], dict[str, Any]], None]


def _failure(job: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    """done.json for a job whose worker died (the job could not record it itself)."""
    done = {
        "job_id": job["id"],
        "params": job["params"],
        "status": "failed",
        "error": _one_line(exc),
        "summary": {},
        "summary_columns": [],
        "seconds": None,
        "finished": time.time(),
    }
    folder = Path(job["folder"])
    if folder.is_dir():
        atomic_write_json(folder / "done.json", done)
    return done


def _local_context(imports: Sequence[str]) -> multiprocessing.context.BaseContext:
    """A forkserver context preloading ``imports`` (workers start as forks of a fresh,
    single-threaded server: no numba/embree threads inherited, no re-import per worker);
    spawn where forkserver is not available."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["harness.sweep", *imports])  # used when the server starts
    return ctx


def _run_local(
    payloads: list[dict[str, Any]], workers: int, on_done: OnDone, imports: Sequence[str]
) -> None:
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=_local_context(imports), initializer=_ignore_sigint
    )
    futures: dict[Future, dict[str, Any]] = {}
    try:
        futures = {pool.submit(run_job, p): p for p in payloads}
        for fut in futures_completed(futures):
            job = futures[fut]
            try:
                done = fut.result()
            except Exception as exc:
                done = _failure(job, exc)
            on_done(job, done)
    except BaseException:
        # Running jobs are stopped, not waited for, and their partial folders removed
        # (they are redone next time). ProcessPoolExecutor has no public terminate.
        # Futures are not cancelled first: the pool's manager thread then marks them
        # all broken, instead of failing on cancelled ones (InvalidStateError noise).
        procs = list((getattr(pool, "_processes", None) or {}).values())
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=30)
        _remove_unfinished(payloads)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _remove_unfinished(payloads: list[dict[str, Any]]) -> None:
    """Delete the folders of jobs stopped mid-run (no done.json): they are redone next time."""
    for p in payloads:
        folder = Path(p["folder"])
        if folder.is_dir() and read_done(folder, p["id"]) is None:
            shutil.rmtree(folder, ignore_errors=True)


@contextmanager
def dask_client(
    workers: int = 2, scheduler: str | None = None, quiet: int = logging.ERROR
) -> Iterator[Any]:
    """A client of the scheduler at ``scheduler``, else of a ``LocalCluster`` of ``workers``
    single-threaded worker processes (started and closed here).

    The local cluster's logs stop below level ``quiet`` (INFO with ``-v``), and its workers
    are started with SIGINT ignored, so Ctrl-C reaches the driver alone.
    """
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise HarnessError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        level = logging.INFO if log.isEnabledFor(logging.INFO) else quiet
        logging.getLogger("distributed").setLevel(level)  # the driver's own scheduler too
        with _sigint_ignored():  # the spawned workers inherit it: Ctrl-C is the driver's
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=level,
            )
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _run_dask(
    payloads: list[dict[str, Any]], workers: int, scheduler: str | None, on_done: OnDone
) -> None:
    from distributed import as_completed as dask_completed

    # workers log errors only (a cancelled task's warnings after Ctrl-C are noise;
    # failures reach done.json), unless -v
    with dask_client(workers, scheduler, logging.ERROR) as client:
        futures = []
        try:
            futures = [client.submit(run_job, p, pure=False) for p in payloads]
            by_key = {f.key: p for f, p in zip(futures, payloads, strict=True)}
            for fut in dask_completed(futures):
                job = by_key[fut.key]
                try:
                    done = fut.result()
                except Exception as exc:
                    done = _failure(job, exc)
                on_done(job, done)
        except BaseException:
            if futures:
                client.cancel(futures)
            _remove_unfinished(payloads)
            raise


def _check_reachable(scheduler: str, timeout: float = 5.0) -> None:
    """Refuse a Dask scheduler address that no server answers (before anything is written)."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(scheduler if "://" in scheduler else f"tcp://{scheduler}")
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError as exc:
        raise HarnessError(f"--scheduler {scheduler}: bad address ({exc})") from None
    if not host:
        raise HarnessError(f"--scheduler {scheduler}: bad address (expected tcp://HOST:PORT)")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise HarnessError(f"--scheduler {scheduler}: cannot connect ({exc})") from None


def _remove_stale_temps(root: Path) -> None:
    """Temporary files (harness.io names them ``.<target>.*``) a killed sweep left in ``root``."""
    for tmp in root.glob(".*"):
        if tmp.is_file():
            tmp.unlink(missing_ok=True)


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
    if executor not in EXECUTORS:
        raise HarnessError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    if scheduler and executor != "dask":
        raise HarnessError("--scheduler needs --executor dask")
    if workers < 1:
        raise HarnessError(f"--jobs {workers}: must be at least 1")
    for module in imports:
        importlib.import_module(module)
    jobs = expand(sweep)
    root = sweep_root(sweep, out)
    # everything checked before the first file is written
    if root.exists() and not root.is_dir():
        raise HarnessError(f"{sweep.source}: sweep folder {root} is a file")
    blocking = next((p for p in root.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise HarnessError(f"{sweep.source}: sweep folder {root}: {blocking} is a file")
    if scheduler:
        _check_reachable(scheduler)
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
    done: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        d = read_done(root / "jobs" / job.id, job.id)
        if d is not None and d["status"] == "ok":
            done[job.id] = d
            result.skipped += 1
        else:
            todo.append(payload(job, root, imports))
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
            _run_local(todo, workers, on_done, imports)
        elif todo:
            _run_dask(todo, workers, scheduler, on_done)
    finally:
        # After an interrupt, jobs may have written done.json before the driver heard of it.
        for p in todo:
            if p["id"] not in done and (d := read_done(p["folder"], p["id"])) is not None:
                done[p["id"]] = d
        write_summary()
    for jid, d in done.items():
        if d["status"] == "ok":
            result.ok += 1
        else:
            result.failed += 1
            result.failures[jid] = d.get("error", "")
    if sweep.plot is not None:
        result.report = write_report(sweep, root)
    return result


def plot_sweep(
    frame: pd.DataFrame,
    x: str,
    y: str | Sequence[str],
    group: Sequence[str] = (),
    logx: bool = False,
    logy: bool = False,
    title: str = "",
):
    """Summary metric(s) ``y`` against swept key ``x``, one line per value of ``group``.

    Parameters
    ----------
    frame : DataFrame
        A sweep's tidy summary (one row per job); rows with status other than
        ``ok`` are left out.
    x : column on the horizontal axis (numeric: sorted; else categorical, in order met).
    y : column, or columns (one panel each).
    group : columns whose value combinations get a line each (the other swept keys).
    logx, logy : logarithmic axes.
    title : figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullLocator

    ys = [y] if isinstance(y, str) else list(y)
    missing = [c for c in [x, *ys, *group] if c not in frame.columns]
    if missing:
        raise HarnessError(
            f"plot: column {missing[0]!r} not in the sweep summary "
            f"(columns: {', '.join(map(str, frame.columns))})"
        )
    data = frame[frame["status"] == "ok"] if "status" in frame.columns else frame
    numeric_x = pd.api.types.is_numeric_dtype(data[x])
    categories = list(dict.fromkeys(data[x].astype(str)))
    fig = Figure(figsize=(5.5 * len(ys), 4.0), layout="constrained")
    axes = fig.subplots(1, len(ys), squeeze=False)[0]
    groups = data.groupby(list(group), sort=False) if group else [((), data)]
    for ax, col in zip(axes, ys, strict=True):
        for key, part in groups:
            part = part.sort_values(x) if numeric_x else part
            xs = part[x].to_numpy() if numeric_x else [categories.index(str(v)) for v in part[x]]
            key = key if isinstance(key, tuple) else (key,)
            label = ", ".join(f"{g}={v}" for g, v in zip(group, key, strict=True)) or None
            ax.plot(xs, part[col].to_numpy(dtype=np.float64), marker="o", label=label)
        if logx and numeric_x:
            ax.set_xscale("log")
        if numeric_x:  # a sweep has few x values: label exactly those
            values = np.unique(data[x].to_numpy(dtype=np.float64))
            ax.set_xticks(values, [f"{v:g}" for v in values])
            ax.xaxis.set_minor_locator(NullLocator())
        else:
            ax.set_xticks(range(len(categories)), categories, rotation=20)
        if logy:
            ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel(col)
        ax.grid(alpha=0.3)
        if group:
            ax.legend(fontsize="small")
    fig.suptitle(title or f"{', '.join(ys)} vs {x}")
    return fig


def write_report(sweep: Sweep, root: str | Path) -> Path:
    """``report.md`` (summary table and the ``[plot]`` figure) from ``root/summary.csv``."""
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
