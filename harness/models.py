"""Resolving model names: procedural generators, file paths, and the model search path.

A model spec is ``procedural:NAME`` (see :mod:`harness.procedural`), a path to a
mesh file, or a bare name (with or without extension) looked up in the model
search path: ``--models DIR[:DIR...]`` (a ``models`` argument, or
:func:`use_models` around a block), else ``HARNESS_MODEL_PATH``, else ``./models``.
Real models are never part of the project; point the search path at them.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

from harness.errors import HarnessError, ModelNotFound
from harness.mesh import FORMATS, Mesh, check_mesh, load_mesh

log = logging.getLogger(__name__)


_MODELS: ContextVar[str | None] = ContextVar("harness_models", default=None)


@contextmanager
def use_models(models: str | None) -> Iterator[None]:
    """Within the block, ``models`` (if given) is the search path, before ``HARNESS_MODEL_PATH``.

    The CLI's ``--models`` goes through here instead of the process environment;
    sweep jobs still receive it as ``HARNESS_MODEL_PATH`` (:func:`search_path`).
    """
    token = _MODELS.set(models) if models else None
    try:
        yield
    finally:
        if token is not None:
            _MODELS.reset(token)


def search_path_setting() -> str:
    """The search path as set (:func:`use_models`, else ``HARNESS_MODEL_PATH``), or ``""``."""
    return _MODELS.get() or os.environ.get("HARNESS_MODEL_PATH", "")


def search_path(models: str | None = None) -> list[Path]:
    """The model folders, in search order."""
    spec = models or search_path_setting() or "models"
    return [Path(p) for p in spec.split(os.pathsep) if p]


def find_model(spec: str, models: str | None = None) -> Path | None:
    """The file a bare model name or path refers to, or None."""
    p = Path(spec)
    if p.is_file():
        return p
    if p.is_dir() and p.suffix.lower() in FORMATS:
        raise HarnessError(f"{p}: is a folder, not a mesh file")
    for folder in search_path(models):
        for candidate in [folder / spec, *(folder / f"{spec}{ext}" for ext in FORMATS)]:
            if candidate.is_file():
                return candidate
    return None


def resolve_model(spec: str, models: str | None = None, check: bool = True) -> Mesh:
    """Load the model a spec names (see module docstring); log its mesh-check warnings
    (``check``; a Dask worker loading what its driver checked skips them).

    Raises
    ------
    ModelNotFound
        A bare name or path that is no file and not on the search path.
    """
    if spec.startswith("procedural:"):
        from harness.procedural import generate

        return generate(spec.split(":", 1)[1])
    path = find_model(spec, models)
    if path is None:
        where = ", ".join(str(p) for p in search_path(models))
        raise ModelNotFound(f"{spec}: model not found (searched {where}; set HARNESS_MODEL_PATH)")
    mesh = load_mesh(path)
    for line in check_mesh(mesh).warnings() if check else ():
        log.warning("%s: %s", mesh.name, line)
    return mesh
