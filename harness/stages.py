"""Stage timing (wall, CPU, memory, steal) and progress bars for long commands.

:class:`Stages` times named stages of one process: wall seconds, process CPU
seconds (all threads), the resident set size at the stage's end and its peak
during the stage (Linux: the peak is reset at each stage start through
``/proc/self/clear_refs``; elsewhere the process's peak so far), and the share
of the machine's CPU time the hypervisor gave other guests meanwhile (steal,
``/proc/stat``). Progress bars are tqdm bars on a terminal only (``disable=None``:
quiet when stderr is not a TTY, as in CI logs), never with ``progress=False`` and never
inside :func:`quiet` (``harness run -q``, and every sweep job: the experiments' bars too).
"""

from __future__ import annotations

import ctypes
import resource
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_quiet = False


@contextmanager
def quiet() -> Iterator[None]:
    """No progress bar inside the ``with`` body, whatever ``progress`` a caller passes."""
    global _quiet
    before, _quiet = _quiet, True
    try:
        yield
    finally:
        _quiet = before


def bar_disable(progress: bool = True) -> bool | None:
    """tqdm's ``disable`` for a bar: None (on a terminal only) or True (never: ``progress``
    off or inside :func:`quiet`)."""
    return None if progress and not _quiet else True


_M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameter number of the mmap threshold (``malloc.h``)."""


def map_large_arrays(nbytes: int = 1 << 17) -> bool:
    """Fix glibc's mmap threshold at ``nbytes`` (its initial 128 KiB) for this process: every
    larger allocation is a mapping of its own, returned to the system when freed.

    By default glibc raises the threshold to the size of each freed mapping (up to 32 MiB),
    so the arrays a long command allocates block after block then come from the heap, and
    the heap keeps what they free resident (measured: CHANGELOG.md).
    Returns False where there is no glibc ``mallopt`` (the setting is then left alone).
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return bool(mallopt(_M_MMAP_THRESHOLD, int(nbytes)))


def _status_kb(field: str) -> float:
    """A ``/proc/self/status`` field in KiB (NaN where it is missing)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return float(line.split()[1])
    except OSError:
        pass
    return float("nan")


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def rss_mb() -> float:
    """Current resident set size, MB (NaN off Linux)."""
    return _status_kb("VmRSS") / 1024.0


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far (since the last stage reset), MB."""
    hwm = _status_kb("VmHWM")
    if hwm == hwm:  # not NaN
        return hwm / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def steal_jiffies() -> tuple[float, float]:
    """(busy, steal) jiffies of all CPUs from ``/proc/stat`` (zeros where it is missing)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError, IndexError):
        return 0.0, 0.0
    return float(v[0] + v[1] + v[2] + v[5] + v[6]), float(v[7])


class Stages:
    """Times named stages; :attr:`rows` holds one dict per finished stage.

    Parameters
    ----------
    progress : bool
        Whether :meth:`bar` may show bars (on a terminal).
    """

    def __init__(self, progress: bool = True) -> None:
        self.progress = progress
        self.rows: list[dict[str, Any]] = []

    @contextmanager
    def stage(self, name: str, spinner: bool = True, **info: Any) -> Iterator[dict[str, Any]]:
        """Time the ``with`` body as stage ``name``; ``info`` (and what the body adds to the
        yielded dict) is stored with it. ``spinner``: a bar with the stage's name and running
        time (for stages without a bar of their own)."""
        row: dict[str, Any] = {"stage": name, **info}
        spin = (
            self._spinner(f"{info['model']}: {name}" if "model" in info else name)
            if spinner
            else None
        )
        reset = _reset_peak()
        busy0, steal0 = steal_jiffies()
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            yield row
        finally:
            if spin is not None:
                spin()
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            busy, steal = (a - b for a, b in zip(steal_jiffies(), (busy0, steal0), strict=True))
            row.update(
                wall_s=wall,
                cpu_s=cpu,
                cores=cpu / wall if wall > 0 else float("nan"),
                rss_mb=rss_mb(),
                peak_rss_mb=peak_rss_mb() if reset else float("nan"),
                steal_pct=100.0 * steal / (busy + steal) if busy + steal > 0 else float("nan"),
            )
            self.rows.append(row)

    def _spinner(self, desc: str):
        """Show ``desc`` and the elapsed time, refreshed twice a second; returns the stopper
        (None when no bar is shown)."""
        bar = self.bar(None, desc, bar_format="{desc}: {elapsed}")
        if bar.disable:
            return None
        done = threading.Event()

        def refresh() -> None:
            while not done.wait(0.5):
                bar.refresh()

        thread = threading.Thread(target=refresh, daemon=True)
        thread.start()

        def stop() -> None:
            done.set()
            thread.join()
            bar.close()

        return stop

    def bar(self, total: int | None, desc: str, unit: str = "it", **kw: Any):
        """A tqdm bar (a no-op object when progress is off or stderr is not a terminal)."""
        from tqdm import tqdm  # (the terminal bar: tqdm.auto would also import asyncio)

        return tqdm(
            total=total, desc=desc, unit=unit, disable=bar_disable(self.progress),
            leave=False, dynamic_ncols=True, **kw,
        )  # fmt: skip
