"""The ``harness`` command line: one subcommand per module listed in ``COMMANDS``.

Each command module defines ``register(subparsers)``, which adds its parser and
sets ``func(args) -> int``. Bad input (:class:`HarnessError`) prints one line
and exits 2; Ctrl-C exits 130, SIGTERM 143 and SIGHUP 129, all after the same cleanup
(staged outputs removed, worker processes stopped).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

from harness.errors import HarnessError

COMMANDS = [
    "harness.commands.basic",
    "harness.commands.exceptions",
    "harness.commands.cluster",
    "harness.commands.sweep",
    "harness.commands.solve",
]


REDELIVER_DELAY = 1e-3
"""Seconds after which a signal whose exception was ignored is delivered again."""


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread so that cleanup (staging folders,
    worker processes) runs as for Ctrl-C; the exit code is then 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _on_signal(signum: int, frame: object) -> None:
    raise Terminated(signum)


def _redelivering(previous: Callable[[Any], object]) -> Callable[[Any], None]:
    """A ``sys.unraisablehook``: a signal's exception that Python had to ignore (its
    handler ran inside a weakref callback or a finaliser, whose exceptions cannot
    propagate) is sent to the process again a millisecond later, from a timer thread, when
    the callback has ended (sent from the hook itself, its handler would run inside the hook
    and be ignored again), so the run still stops; anything else goes to ``previous``."""

    def hook(unraisable: Any) -> None:
        exc = unraisable.exc_value
        if isinstance(exc, KeyboardInterrupt):
            signum = exc.signum if isinstance(exc, Terminated) else signal.SIGINT
            timer = threading.Timer(REDELIVER_DELAY, os.kill, (os.getpid(), signum))
            timer.daemon = True
            timer.start()
        else:
            previous(unraisable)

    hook.redelivers_signals = True  # type: ignore[attr-defined]
    return hook


def install_signal_handlers() -> None:
    """SIGTERM and SIGHUP raise :class:`Terminated` in the main thread (Ctrl-C raises
    ``KeyboardInterrupt`` as usual), and a signal whose exception was ignored is delivered
    again (:func:`_redelivering`)."""
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            signal.signal(sig, _on_signal)
    if not getattr(sys.unraisablehook, "redelivers_signals", False):
        sys.unraisablehook = _redelivering(sys.unraisablehook)


class OneLineParser(argparse.ArgumentParser):
    """argparse with usage errors on one line (``harness CMD: error: ...``), exit code 2."""

    def error(self, message: str):
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="harness",
        description="Face cluster radiosity bounds-validation harness (Willmott 2000, ch. 4).",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command ``argv`` (default: the process's own arguments); returns the exit
    code."""
    code = _run(argv)
    if argv is None:  # (in-process callers pass argv)
        _exit_now(code)
    return code


def _exit_now(code: int) -> None:
    """End the process with ``code`` once a command is done: the exit handlers run (logging's
    among them) and the streams are flushed, but the interpreter's teardown, which frees
    every module and object one by one (numba's, LLVM's and pandas' graphs, the model's
    arrays; ~0.3 s of a 100k run under load, CHANGELOG.md), is skipped: the system takes
    the memory back at once. Returns (and the process exits normally, waiting for them)
    while another non-daemon thread or a child process runs."""
    mp = sys.modules.get("multiprocessing")
    main_thread = threading.main_thread()
    if any(t is not main_thread and not t.daemon for t in threading.enumerate()) or (
        mp is not None and mp.active_children()
    ):
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe or stream: nothing left to deliver
            pass
    os._exit(code)


def _run(argv: list[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, already printed)
        return int(exc.code or 0)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if threading.current_thread() is threading.main_thread():
        install_signal_handlers()
    try:
        return int(args.func(args) or 0)
    except HarnessError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        print(f"harness: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return 128 + exc.signum if terminated else 130
    except OSError as exc:  # an unusable output or input path the checks did not foresee
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"harness: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
