"""Shared plumbing of the experiment entries: model → tree → attributes, report folder setup.

No math: this wires library stages together (caching the hierarchy by
content hash) and reports which models were skipped.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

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
    for spec in tqdm(config.models, desc=desc, unit="model"):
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
