"""The environment a result was produced in, saved beside it as ``env.json``.

:func:`environment` returns a JSON-able dict: Python version, platform, CPU
count, the versions of the packages the results depend on, and the git commit
of the working tree the ``harness`` package was imported from (``"unknown"``
outside a git checkout; ``dirty`` says whether tracked files had local changes).
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

PACKAGES = ("numpy", "numba", "embreex", "trimesh", "pandas", "dask", "distributed")


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str]:
    """Installed version of each distribution in ``names`` (``"not installed"`` if absent)."""
    versions = {}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def git_commit(path: str | Path | None = None) -> tuple[str, bool | None]:
    """``(commit, dirty)`` of the git work tree holding ``path`` (default: this package).

    Returns ``("unknown", None)`` when ``path`` is not in a git work tree or git is missing.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=where, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()

    try:
        commit = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return "unknown", None
    return commit, dirty


def environment() -> dict[str, Any]:
    """Everything :mod:`harness.envinfo` records, as a JSON-able dict."""
    commit, dirty = git_commit()
    return {
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "packages": package_versions(),
        "git_commit": commit,
        "git_dirty": dirty,
    }
