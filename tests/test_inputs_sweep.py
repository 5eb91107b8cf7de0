"""Signals to ``harness sweep run``: every child ends, stderr has no thread or semaphore noise."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest
from test_sweep import _cli, _finished, _sleepy_sweep, wait_for


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize(
    "sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["SIGINT", "SIGTERM", "SIGHUP"]
)
def test_signal_ends_every_child_quietly(tmp_path, sig):
    path, jobs, root = _sleepy_sweep(tmp_path)
    proc = _cli(path, "--jobs", "2", start_new_session=True)
    try:
        wait_for(lambda: _finished(root) or proc.poll() is not None)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        wait_for(lambda: _group_gone(proc.pid), timeout=20)  # forkserver, workers, tracker
    finally:
        if not _group_gone(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == (130 if sig == signal.SIGINT else 128 + sig), err
    for noise in ("Traceback", "Exception in thread", "InvalidStateError", "leaked", "semaphore"):
        assert noise not in err, err
    finished = _finished(root)
    assert 1 <= len(finished) < len(jobs)
    assert {p.name for p in (root / "jobs").iterdir()} == finished


_IGNORED_SIGNAL = textwrap.dedent(
    """
    import signal, sys, time, weakref
    from harness import cli

    cli.install_signal_handlers()
    signal.signal(signal.SIGINT, signal.default_int_handler)  # ignored if started in the background

    class Probe:
        pass

    def callback(ref):
        signal.raise_signal(signal.SIG)
        n = 0
        for _ in range(1000):  # the handler runs here, where its exception is ignored
            n += 1

    probe = Probe()
    ref = weakref.ref(probe, callback)
    try:
        del probe
        deadline = time.monotonic() + 30  # busy, not asleep: the GIL changes hands
        while time.monotonic() < deadline:
            pass
    except KeyboardInterrupt as exc:
        print(type(exc).__name__, getattr(exc, "signum", signal.SIGINT))
        sys.exit(0)
    print("lost")
    """
)


@pytest.mark.parametrize("sig", ["SIGINT", "SIGHUP"])
def test_a_signal_raised_inside_a_weakref_callback_still_stops_the_run(sig):
    """The signal's exception in a callback, where Python ignores it (CI saw a sweep finish
    with exit 0 after SIGHUP), is delivered again, once, with nothing on stderr."""
    code = _IGNORED_SIGNAL.replace("signal.SIG)", f"signal.{sig})")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    want = "KeyboardInterrupt" if sig == "SIGINT" else "Terminated"
    assert proc.stdout.split() == [want, str(int(getattr(signal, sig)))], proc.stdout + proc.stderr
    assert proc.returncode == 0 and not proc.stderr, proc.stderr


def test_unreachable_scheduler_writes_nothing(tmp_path, capsys):
    from test_inputs_cli import assert_clean_error

    path, _, root = _sleepy_sweep(tmp_path)
    argv = ["sweep", "run", path, "--plugin", "test_sweep", "--executor", "dask"]
    assert_clean_error(capsys, [*argv, "--scheduler", "tcp://127.0.0.1:1"], tmp_path, "connect")
    assert not root.exists()


def test_ctrl_c_on_dask_is_one_line_and_drops_partial_jobs(tmp_path):
    """The LocalCluster's workers log errors only: no CancelledError warnings after Ctrl-C."""
    path, jobs, root = _sleepy_sweep(tmp_path)
    proc = _cli(path, "--jobs", "2", "--executor", "dask", start_new_session=True)
    try:
        wait_for(lambda: _finished(root) or proc.poll() is not None, timeout=120)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        wait_for(lambda: _group_gone(proc.pid), timeout=20)
    finally:
        if not _group_gone(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert err.strip() == "harness: interrupted", err
    assert 1 <= len(_finished(root)) < len(jobs)
    assert {p.name for p in (root / "jobs").iterdir()} == _finished(root)
