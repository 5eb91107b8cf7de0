"""One sweep job: its picklable payload, running it in its folder, and its ``done.json``
(see :mod:`harness.sweep`)."""

from __future__ import annotations

import copy
import importlib
import json
import logging
import os
import shutil
import socket
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from harness.config import EXPERIMENTS, config_from_dict
from harness.errors import HarnessError
from harness.io import atomic_write_json, atomic_write_text
from harness.stages import quiet
from harness.sweep.spec import Job

log = logging.getLogger(__name__)


#: Files tried, in order, for a job's scalar summary (first row, numeric columns).
SUMMARY_FILES = ("summary.csv", "table4.csv", "error.csv")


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
    traceback, if the experiment raised) and ``done.json`` last; no progress bar (the
    sweep's bar over the jobs is the progress). An exception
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
        with quiet():  # the driver's bar over the jobs is the progress, not each job's own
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


def failure_done(job: dict[str, Any], exc: BaseException) -> dict[str, Any]:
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


def remove_unfinished(payloads: list[dict[str, Any]]) -> None:
    """Delete the folders of jobs stopped mid-run (no done.json): they are redone next time."""
    for p in payloads:
        folder = Path(p["folder"])
        if folder.is_dir() and read_done(folder, p["id"]) is None:
            shutil.rmtree(folder, ignore_errors=True)
