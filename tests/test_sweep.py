"""Parameter sweeps: expansion and ids, executors agree, restart after SIGKILL, failures, Ctrl-C.

The sweeps run a tiny experiment kind registered here (``sweep_probe``): it
sleeps, optionally fails, writes a deterministic summary row and leaves one
marker file per start and per finish in ``params.log_dir`` (outside the job
folder, which a rerun clears), so tests can count how often each job ran.
Workers import this module (``imports=["test_sweep"]`` / ``--plugin test_sweep``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import pytest

from harness.config import config_from_dict, register_experiment
from harness.errors import HarnessError
from harness.io import atomic_write_csv, atomic_write_json
from harness.sweep import expand, job_id, load_sweep, read_job_summary, run_sweep

HERE = Path(__file__).resolve().parent
PLUGIN = [Path(__file__).stem]


@dataclass(frozen=True)
class ProbeParams:
    value: float = 1.0
    sleep: float = 0.0
    log_dir: str = ""


@register_experiment("sweep_probe", ProbeParams)
def run_probe(cfg) -> Path:
    """Test experiment: fails for a negative value, else a summary derived from the params."""
    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    p = cfg.params
    log = Path(p.log_dir)
    log.mkdir(parents=True, exist_ok=True)
    (log / f"{cfg.name}.{uuid.uuid4().hex}.start").touch()
    time.sleep(p.sleep)
    if p.value < 0:
        raise ValueError(f"probe asked to fail (value {p.value})")
    ident = json.dumps([dataclasses.asdict(p), dataclasses.asdict(cfg.hierarchy)], sort_keys=True)
    digest = int(hashlib.sha256(ident.encode()).hexdigest()[:12], 16)
    atomic_write_csv(
        out / "summary.csv",
        pd.DataFrame(
            {"label": ["probe"], "score": [p.value * cfg.hierarchy.fit], "digest": [digest]}
        ),
    )
    atomic_write_json(out / "stamp.json", {"pid": os.getpid(), "ns": time.time_ns()})
    (log / f"{cfg.name}.{uuid.uuid4().hex}.finish").touch()
    return out


def write_sweep(tmp: Path, sweep: str, base: str = "", name: str = "probe") -> Path:
    text = f"""
experiment = "sweep_probe"
name = "{name}"
out = "{tmp / "results"}"
{base}
[sweep]
{sweep}
"""
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def starts(log: Path, jid: str, kind: str = "start") -> int:
    return len(list(log.glob(f"{jid}.*.{kind}")))


def hidden_files(root: Path) -> list[Path]:
    return [p for p in root.rglob(".*") if p.is_file()]


def wait_for(predicate, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out waiting")
        time.sleep(0.02)


def test_expansion_cross_product_and_stable_ids(tmp_path):
    a = load_sweep(
        write_sweep(
            tmp_path,
            '"hierarchy.fit" = [0.5, 1, 2]\n"params.value" = [1.0, 3.0]\n',
            "[params]\nsleep = 0.0\nlog_dir = 'x'\n[vpa]\nseed = 3\nsamples = 4\n",
            name="a",
        )
    )
    # Same values: keys, lists and base tables in another order, unquoted dotted keys.
    b = load_sweep(
        write_sweep(
            tmp_path,
            "params.value = [3.0, 1.0]\nhierarchy.fit = [2.0, 0.5, 1.0]\n",
            "[vpa]\nsamples = 4\nseed = 3\n[params]\nlog_dir = 'x'\nsleep = 0.0\n",
            name="b",
        )
    )
    ja, jb = expand(a), expand(b)
    assert len(ja) == 6 and len({j.id for j in ja}) == 6

    def by_params(jobs):
        return {frozenset((k, float(v)) for k, v in j.params.items()): j.id for j in jobs}

    assert by_params(ja) == by_params(jb)
    # The id is the hash of the resolved config, whichever way it was written.
    plain = config_from_dict(
        {
            "experiment": "sweep_probe",
            "name": "other",
            "out": "elsewhere",
            "hierarchy": {"fit": 2.0},
            "vpa": {"seed": 3, "samples": 4},
            "params": {"value": 3.0, "log_dir": "x"},
        }
    )
    assert (
        job_id(plain) == by_params(ja)[frozenset({("hierarchy.fit", 2.0), ("params.value", 3.0)})]
    )
    # A changed base value changes every id.
    c = load_sweep(
        write_sweep(
            tmp_path, '"hierarchy.fit" = [0.5, 1, 2]\n"params.value" = [1.0, 3.0]\n', name="c"
        )
    )
    assert not {j.id for j in expand(c)} & {j.id for j in ja}


@pytest.mark.parametrize(
    ("sweep", "match"),
    [
        (
            '"hierarchy.fitt" = [1, 2]',
            r"unknown key 'hierarchy\.fitt' \(valid keys: models, hierarchy\.fit",
        ),
        ('"params.nope" = [1, 2]', r"unknown key 'params\.nope'.*params\.value, params\.sleep"),
        ('name = ["a", "b"]', r"unknown key 'name'"),
        ('"vpa.seed" = 3', r"vpa\.seed must be a non-empty list"),
        ('"directions.count" = [100, "many"]', r"sweep job .*many.*count must be an integer"),
        ('"params.value" = [1, 1.0]', r"same config"),
    ],
)
def test_bad_sweep_fails_before_any_job(tmp_path, sweep, match):
    path = write_sweep(tmp_path, sweep, f"[params]\nlog_dir = '{tmp_path / 'log'}'\n")
    with pytest.raises(HarnessError, match=match):
        run_sweep(load_sweep(path), imports=PLUGIN)
    assert not (tmp_path / "results").exists()
    assert not (tmp_path / "log").exists()


def test_job_summary_convention(tmp_path):
    pd.DataFrame({"model": ["a", "b"], "pct_gt_0": [0.5, 0.7], "pairs": [10, 20]}).to_csv(
        tmp_path / "table4.csv", index=False
    )
    assert read_job_summary(tmp_path) == {"pct_gt_0": 0.5, "pairs": 10}
    pd.DataFrame({"x": [2.5]}).to_csv(tmp_path / "summary.csv", index=False)
    assert read_job_summary(tmp_path) == {"x": 2.5}  # summary.csv wins
    assert read_job_summary(tmp_path / "nothing") == {}
    solve = tmp_path / "solve"
    solve.mkdir()
    pd.DataFrame({"L1": [0.25], "below_noise_L1": [True]}).to_csv(solve / "error.csv", index=False)
    assert read_job_summary(solve) == {"L1": 0.25}  # booleans are not summary columns


def test_failing_job_recorded_others_finish_and_retried(tmp_path):
    log = tmp_path / "log"
    path = write_sweep(
        tmp_path,
        '"params.value" = [2.0, -1.0, 3.0]',
        f"[params]\nlog_dir = '{log}'\n[plot]\nx = 'params.value'\ny = 'score'\n",
    )
    sweep = load_sweep(path)
    jobs = expand(sweep)
    result = run_sweep(sweep, workers=2, imports=PLUGIN)
    assert (result.total, result.ok, result.failed, result.skipped) == (3, 2, 1, 0)
    summary = pd.read_csv(result.root / "summary.csv", keep_default_na=False, dtype={"job_id": str})
    assert list(summary["job_id"]) == [j.id for j in jobs]
    assert list(summary["status"]) == ["ok", "failed", "ok"]
    assert "probe asked to fail (value -1.0)" in summary["error"][1]
    assert list(summary["score"][[0, 2]].astype(float)) == [2.0, 3.0]
    bad = result.root / "jobs" / jobs[1].id
    done = json.loads((bad / "done.json").read_text())
    assert done["status"] == "failed" and "probe asked to fail" in done["error"]
    assert "ValueError" in (bad / "error.txt").read_text()
    report = (result.root / "report.md").read_text()
    assert "2 ok, 1 failed" in report and ".png" in report
    assert list(result.root.glob("*.png"))

    # Rerun: the ok jobs are skipped, the failed one is retried.
    stamp = (result.root / "jobs" / jobs[0].id / "stamp.json").read_text()
    again = run_sweep(sweep, workers=1, imports=PLUGIN)
    assert (again.skipped, again.ok, again.failed) == (2, 2, 1)
    # Rows read back from done.json give the same table as rows fresh from the workers.
    rerun = pd.read_csv(result.root / "summary.csv", keep_default_na=False, dtype={"job_id": str})
    pd.testing.assert_frame_equal(rerun.drop(columns="seconds"), summary.drop(columns="seconds"))
    assert list(rerun.columns)[-2:] == ["score", "digest"]  # the experiment's column order
    assert [starts(log, j.id) for j in jobs] == [1, 2, 1]
    assert (result.root / "jobs" / jobs[0].id / "stamp.json").read_text() == stamp
    assert not hidden_files(result.root)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_sweep_run_q_draws_no_progress_bar(tmp_path, monkeypatch):
    """``harness sweep run -q`` draws no bar even on a terminal; without ``-q`` its bar over
    the jobs shows (the rerun skips the finished job and still draws it)."""
    from harness.cli import main

    path = write_sweep(tmp_path, '"params.value" = [1.0]', f"[params]\nlog_dir = '{tmp_path}'\n")

    def stderr_of(*flags: str) -> str:
        err = _Terminal()
        monkeypatch.setattr(sys, "stderr", err)
        assert main(["sweep", "run", str(path), "--plugin", PLUGIN[0], *flags]) == 0
        monkeypatch.setattr(sys, "stderr", sys.__stderr__)
        return err.getvalue()

    assert "probe:" not in stderr_of("-q")
    assert "probe:" in stderr_of()


def test_a_job_draws_no_bar_of_its_own(tmp_path, monkeypatch):
    """A job's experiment runs inside :func:`harness.stages.quiet`: the hierarchy experiment
    that draws its bar on a terminal under ``harness.run`` draws none as a sweep job."""
    import harness
    from harness.sweep.jobs import payload, run_job

    cfg = tmp_path / "h.toml"
    cfg.write_text(
        'experiment = "hierarchy"\nname = "h"\nmodels = ["procedural:teacup"]\n'
        f'out = "{tmp_path / "r"}"\n[sweep]\n"params.cache" = [false]\n'
    )
    (job,) = expand(load_sweep(cfg))
    p = payload(job, tmp_path / "r" / "h")
    for key, value in p["env"].items():
        monkeypatch.setenv(key, value)  # run_job sets them; restored after the test
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    assert run_job(p)["status"] == "ok"
    assert "hierarchy:" not in err.getvalue()
    plain = tmp_path / "plain.toml"
    plain.write_text('experiment = "hierarchy"\nname = "p"\nmodels = ["procedural:teacup"]\n')
    harness.run(plain, out=tmp_path / "direct")
    assert "hierarchy:" in err.getvalue()


def test_dask_cluster_matches_local_executor(tmp_path):
    from distributed import LocalCluster

    path = write_sweep(
        tmp_path,
        '"hierarchy.fit" = [0.5, 2.0]\n"params.value" = [1.5, -1.0, 4.0]',
        f"[params]\nlog_dir = '{tmp_path / 'log'}'\n",
    )
    sweep = load_sweep(path)
    local = run_sweep(sweep, out=tmp_path / "local", workers=2, imports=PLUGIN)
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        dask = run_sweep(
            sweep,
            out=tmp_path / "dask",
            executor="dask",
            scheduler=cluster.scheduler_address,
            imports=PLUGIN,
        )
    assert (dask.ok, dask.failed) == (local.ok, local.failed) == (4, 2)
    a = pd.read_csv(local.root / "summary.csv").drop(columns="seconds")
    b = pd.read_csv(dask.root / "summary.csv").drop(columns="seconds")
    pd.testing.assert_frame_equal(a, b)
    assert len(a) == 6 and a["score"].notna().sum() == 4
    for job in expand(sweep):
        name = f"jobs/{job.id}/summary.csv"
        if job.params["params.value"] > 0:
            assert (local.root / name).read_bytes() == (dask.root / name).read_bytes()


def _cli(config: Path, *extra: str, **kw) -> subprocess.Popen:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [sys.executable, "-m", "harness.cli", "sweep", "run", str(config), "--plugin", PLUGIN[0]]
    return subprocess.Popen(
        [*cmd, *extra],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
        **kw,
    )


def _default_sigint() -> None:
    """Give the child Ctrl-C's default action even if the test runner was started with SIGINT
    ignored (a background job of a non-interactive shell), as a terminal's sweep has it."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sleepy_sweep(tmp_path: Path) -> tuple[Path, list, Path]:
    log = tmp_path / "log"
    path = write_sweep(
        tmp_path,
        '"params.value" = [1.0, 2.0, 3.0, 4.0]',
        f"[params]\nsleep = 0.5\nlog_dir = '{log}'\n",
    )
    return path, expand(load_sweep(path)), tmp_path / "results" / "probe"


def _finished(root: Path) -> set[str]:
    return {p.parent.name for p in (root / "jobs").glob("*/done.json")}


def test_sigkill_mid_run_then_restart_runs_each_job_once(tmp_path):
    path, jobs, root = _sleepy_sweep(tmp_path)
    proc = _cli(path, "--jobs", "1", start_new_session=True)
    try:
        wait_for(lambda: _finished(root) or proc.poll() is not None)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
    before = _finished(root)
    assert 1 <= len(before) < len(jobs), before
    stamps = {j: (root / "jobs" / j / "stamp.json").read_text() for j in before}
    # The summary left behind is consistent: it lists finished jobs only.
    assert set(pd.read_csv(root / "summary.csv", dtype={"job_id": str})["job_id"]) <= before

    proc = _cli(path, "--jobs", "1")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert f"{len(before)} already finished" in out
    summary = pd.read_csv(root / "summary.csv", dtype={"job_id": str})
    assert list(summary["job_id"]) == [j.id for j in jobs]
    assert (summary["status"] == "ok").all()
    log = tmp_path / "log"
    assert [starts(log, j.id, "finish") for j in jobs] == [1] * len(jobs)
    for j in before:
        assert starts(log, j) == 1
        assert (root / "jobs" / j / "stamp.json").read_text() == stamps[j]
    for csv in root.rglob("*.csv"):
        assert not pd.read_csv(csv).empty
    assert not hidden_files(root)


def test_ctrl_c_stops_cleanly_keeping_finished_jobs(tmp_path):
    path, jobs, root = _sleepy_sweep(tmp_path)
    proc = _cli(path, "--jobs", "2", start_new_session=True)
    try:
        wait_for(lambda: _finished(root) or proc.poll() is not None)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    finished = _finished(root)
    assert 1 <= len(finished) < len(jobs)
    summary = pd.read_csv(root / "summary.csv", dtype={"job_id": str})
    assert set(summary["job_id"]) == finished and (summary["status"] == "ok").all()
    # Jobs stopped mid-run leave no partial folder (and no temporary file) behind.
    assert {p.name for p in (root / "jobs").iterdir()} == finished
    assert not hidden_files(root)

    def group_gone() -> bool:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        return False

    wait_for(group_gone, timeout=10)  # the workers were stopped, not orphaned


@pytest.mark.parametrize(
    "path", sorted((HERE.parent / "configs" / "sweeps").glob("*.toml")), ids=lambda p: p.stem
)
def test_shipped_sweep_configs_expand(path):
    """Every configs/sweeps file is valid against its experiment's params, and plots a swept key."""
    from harness.config import EXPERIMENTS, read_toml

    kind = read_toml(path)["experiment"]
    assert kind in EXPERIMENTS, f"{path.name}: experiment {kind!r} is not registered"
    sweep = load_sweep(path)
    jobs = expand(sweep)
    assert len(jobs) == math.prod(len(v) for v in sweep.axes.values())
    assert sweep.plot is not None and sweep.plot.x in sweep.axes
