"""``experiment = "hierarchy"``: build (or load) each model's face cluster hierarchy; tabulate.

Writes ``<out>/<name>/hierarchy.csv`` (model, faces, nodes, max_depth,
mean_leaf_depth, balance, joins, seconds, cached) beside the resolved config
and environment. Models not on the search path are skipped with a warning.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tqdm.auto import tqdm

from harness.config import Config, register_experiment
from harness.errors import ModelNotFound
from harness.hierarchy import build_hierarchy, cached_hierarchy, tree_summary
from harness.io import atomic_write_csv
from harness.models import resolve_model
from harness.report import write_run_info
from harness.stages import bar_disable

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HierarchyParams:
    """``cache``: load/store hierarchies in the content-hash cache (:mod:`harness.cache`)."""

    cache: bool = True


@register_experiment("hierarchy", HierarchyParams)
def run(config: Config) -> Path:
    params: HierarchyParams = config.params
    out = config.out_dir
    write_run_info(config, out)
    rows = []
    for spec in tqdm(config.models, desc="hierarchy", unit="model", disable=bar_disable()):
        try:
            mesh = resolve_model(spec)
        except ModelNotFound as exc:
            log.warning("skipping %s: %s", spec, exc)
            continue
        t0 = time.perf_counter()
        if params.cache:
            tree, cached = cached_hierarchy(mesh, config.hierarchy)
        else:
            tree, cached = build_hierarchy(mesh, config.hierarchy), False
        seconds = time.perf_counter() - t0
        rows.append(
            {
                "model": spec,
                "faces": mesh.n_faces,
                **tree_summary(tree),
                "seconds": seconds,
                "cached": cached,
            }
        )
    columns = ["model", "faces", "nodes", "max_depth", "mean_leaf_depth", "balance", "joins"]
    atomic_write_csv(
        out / "hierarchy.csv", pd.DataFrame(rows, columns=[*columns, "seconds", "cached"])
    )
    return out
