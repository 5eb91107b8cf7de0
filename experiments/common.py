"""Shared plumbing of the experiment entries: model → tree → attributes, report folder setup.

No math: this wires library stages together (caching the hierarchy by
content hash) and reports which models were skipped.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from harness import select
from harness.api import load
from harness.attributes import ClusterAttrs
from harness.config import Config
from harness.directions import sphere_directions
from harness.errors import ModelNotFound
from harness.mesh import Mesh
from harness.report import Report, write_run_info
from harness.tree import ClusterTree

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Prepared:
    """One model ready for the estimators."""

    spec: str
    mesh: Mesh
    tree: ClusterTree
    attrs: ClusterAttrs
    seconds: float
    cached: bool


def prepare(spec: str, config: Config) -> Prepared:
    """Load ``spec``, build (or load the cached) hierarchy, compute the attributes."""
    t0 = time.perf_counter()
    m = load(spec, weights=config.hierarchy)
    attrs = m.attributes
    return Prepared(spec, m.mesh, m.tree, attrs, time.perf_counter() - t0, bool(m.tree_from_cache))


def models(config: Config, skipped: list[str], desc: str) -> Iterator[Prepared]:
    """Prepared models of the config in order, with a progress bar; missing ones are skipped.

    A model that is not on the search path is appended to ``skipped`` (with the
    reason) instead of failing the run: real models are optional.
    """
    for spec in tqdm(config.models, desc=desc, unit="model", disable=None):
        try:
            yield prepare(spec, config)
        except ModelNotFound as exc:
            log.warning("skipping %s: %s", spec, exc)
            skipped.append(f"{spec} (not found on the model search path)")


def directions(config: Config) -> np.ndarray:
    """The config's direction set."""
    return sphere_directions(config.directions.count, config.directions.method)


def start(config: Config, title: str) -> Report:
    """A fresh report in ``config.out_dir`` with the resolved config and environment saved."""
    write_run_info(config, config.out_dir)
    return Report(config.out_dir, title)


def skipped_note(report: Report, skipped: list[str], loaded: bool = True) -> bool:
    """Say which models were skipped (if any) and whether none loaded; returns ``loaded``."""
    if skipped:
        report.text("**Skipped models:** " + "; ".join(skipped) + ".")
    if not loaded:
        report.text("No model could be loaded.")
    return loaded


def tree_note(items: list[Prepared]) -> str:
    """One line per model: faces, tree depth, time to prepare."""
    return "\n".join(
        f"* `{p.spec}`: {p.mesh.n_faces} faces, {p.tree.n_nodes} clusters, max depth "
        f"{int(p.tree.depth.max())}; hierarchy {'from cache' if p.cached else 'built'}, "
        f"prepared in {p.seconds:.2f} s"
        for p in items
    )


@dataclass(frozen=True)
class PairParams:
    """The cluster pair of :func:`harness.select.choose_pair`: the minimal "small flat"
    cluster with ≥ ``min_faces`` faces and its nearest ancestor with ≥ ``ancestor_factor``
    × the faces (parameters shared by the pair figures)."""

    min_faces: int = 32
    ancestor_factor: float = 4.0


def chosen_pairs(
    config: Config, skipped: list[str], desc: str
) -> Iterator[tuple[Prepared, int, int, dict[str, np.ndarray]]]:
    """Per loadable model (:func:`models`): the model, its small flat cluster, that cluster's
    ancestor, and the RMS errors the choice used (``config.params`` a :class:`PairParams`)."""
    p = config.params
    for m in models(config, skipped, desc):
        flat, anc, rms = select.choose_pair(
            m.tree, m.attrs, directions(config), p.min_faces, p.ancestor_factor
        )
        yield m, flat, anc, rms


def cluster_columns(m: Prepared, c: int, label: str) -> dict[str, object]:
    """The leading columns of a chosen cluster's rows: model, cluster, label, depth, faces."""
    return {
        "model": m.spec,
        "cluster": c,
        "label": label,
        "depth": int(m.tree.depth[c]),
        "n_faces": int(m.tree.sizes[c]),
    }


def write_frames(
    report: Report, skipped: list[str], frames: list[pd.DataFrame], stem: str, **columns: object
) -> pd.DataFrame | None:
    """The per-model frames as one, with constant ``columns`` added, written to
    ``<stem>.csv``; None (after :func:`skipped_note` says so) when no model loaded."""
    if not skipped_note(report, skipped, bool(frames)):
        return None
    df = pd.concat(frames, ignore_index=True)
    for name, value in columns.items():
        df[name] = value
    report.csv(df, stem)
    return df


def found_models(names: Sequence[str], models: str | None) -> list[str]:
    """The ``names`` on the model search path ``models``; says which were skipped."""
    from harness.models import find_model

    found = [m for m in names if find_model(m, models) is not None]
    missing = [m for m in names if m not in found]
    if missing:
        print(f"not found on the model search path (skipped): {', '.join(missing)}")
    return found


def measure_each(
    specs: Sequence[str],
    measure: Callable[..., dict],
    args: tuple,
    describe: Callable[[dict], str],
    out: Path,
) -> Path:
    """A benchmark's rows: ``measure(spec, *args)`` for each spec in a fresh spawned process
    (its timings and peak RSS are its own), one printed line per row (``describe``), the
    rows written to the CSV ``out``."""
    from harness.io import atomic_write_csv

    ctx = multiprocessing.get_context("spawn")
    rows = []
    for spec in specs:
        with ctx.Pool(1) as pool:
            rows.append(pool.apply(measure, (spec, *args)))
        print(describe(rows[-1]), flush=True)
    atomic_write_csv(out, pd.DataFrame(rows))
    print(f"wrote {out} ({os.cpu_count()} CPUs)")
    return out


def staged(fn: Callable[[], object], stages: dict[str, tuple[str, str]]):
    """Run ``fn()`` with the CPU seconds (process clock: every thread) of some functions.

    ``stages`` maps a column name to ``(module, name)``: the function as that module looks
    it up (``"harness.radiosity.state", "make_links"``, or a method
    ``"harness.radiosity.state", "SolverState.sweep"``), wrapped with a timer for the call
    (a handful of attributes, so no profiler overhead); nested stages include their callees,
    a name the module lacks counts 0. Returns ``(result, wall s, CPU s, {column: CPU s})``.
    """
    import functools
    import importlib

    cols = dict.fromkeys(stages, 0.0)
    patched = []

    def timer(col, f):
        @functools.wraps(f)
        def run(*a, **k):
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                cols[col] += time.process_time() - c0

        return run

    for col, (module, name) in stages.items():
        owner = importlib.import_module(module)
        *path, attr = name.split(".")
        for part in path:
            owner = getattr(owner, part, None)
        if owner is None or not hasattr(owner, attr):
            log.warning("staged: %s has no %s (column %s stays 0)", module, name, col)
            continue
        patched.append((owner, attr, getattr(owner, attr)))
        setattr(owner, attr, timer(col, getattr(owner, attr)))
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        out = fn()
    finally:
        for owner, attr, f in reversed(patched):
            setattr(owner, attr, f)
    return out, time.perf_counter() - t0, time.process_time() - c0, cols
