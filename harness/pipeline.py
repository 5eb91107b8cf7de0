"""The Table 4 pipeline: hierarchy → attributes → directions → (estimators + VPA) → stats.

:func:`run_exceptions` measures one mesh; :func:`exceptions_experiment` runs a
list of models and writes ``table4.csv``, ``clusters.csv``, ``config.json``
and ``env.json`` (and optionally the full per-direction areas) into one folder.
With ``[vpa] estimator = "none"`` no rays are traced: only the SUPA/NUPA and
upper-bound statistics are computed.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.attributes import compute_attributes
from harness.config import Config
from harness.directions import sphere_directions
from harness.errors import HarnessError
from harness.estimators import ESTIMATORS, pack
from harness.mesh import Mesh
from harness.stats import ExceptionStats, threshold_label
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

VPA_ESTIMATORS = ("centroid", "stratified", "none")
#: Above this many faces, keeping every (C, D) area array needs ``force_areas``.
MAX_AREA_FACES = 5000


@dataclass(frozen=True)
class ExceptionsParams:
    """``[params]`` of ``experiment = "exceptions"``.

    ``areas``: also write ``areas_<model>.npz`` with every (C, D) array (small
    models only unless ``force_areas``).
    """

    areas: bool = False
    force_areas: bool = False


def check_config(config: Config) -> None:
    """Reject settings the pipeline cannot run, with one-line messages naming the config file."""
    try:
        _check_settings(config)
    except HarnessError as exc:
        if config.source and not str(exc).startswith(config.source):
            raise HarnessError(f"{config.source}: {exc}") from None
        raise


def _check_settings(config: Config) -> None:
    v = config.vpa
    if v.estimator not in VPA_ESTIMATORS:
        raise HarnessError(
            f"[vpa] estimator: unknown {v.estimator!r} (one of {', '.join(VPA_ESTIMATORS)})"
        )
    if v.samples < 1:
        raise HarnessError(f"[vpa] samples must be >= 1, got {v.samples}")
    if v.estimator == "centroid" and v.samples != 1:
        raise HarnessError(f"[vpa] samples: the centroid estimator uses 1, got {v.samples}")
    if v.threads < 1:
        raise HarnessError(f"[vpa] threads must be >= 1, got {v.threads}")
    s = config.stats
    if not s.thresholds:
        raise HarnessError("[stats] thresholds: need at least one threshold")
    if not all(np.isfinite(s.thresholds)):
        raise HarnessError(f"[stats] thresholds must be finite numbers, got {s.thresholds}")
    if s.block < 1:
        raise HarnessError(f"[stats] block must be >= 1, got {s.block}")
    sphere_directions(config.directions.count, config.directions.method)  # validates


def run_exceptions(
    mesh: Mesh,
    config: Config,
    progress: bool = True,
    *,
    tree: ClusterTree | None = None,
    keep_areas: bool = False,
    force_areas: bool = False,
) -> tuple[dict[str, Any], pd.DataFrame, dict[str, np.ndarray] | None]:
    """Table 4 statistics and bound checks for one mesh.

    Parameters
    ----------
    mesh : Mesh
    config : Config
        Uses ``hierarchy``, ``directions``, ``vpa`` and ``stats``.
    progress : bool
        Show a tqdm bar over directions.
    tree : ClusterTree, optional
        Use this hierarchy instead of building (or loading the cached) one.
    keep_areas : bool
        Also return every estimator's (C, D) array (memory O(C·D)).
    force_areas : bool
        Allow ``keep_areas`` above :data:`MAX_AREA_FACES` faces.

    Returns
    -------
    summary : dict
        One flat row: model, faces, clusters, directions, estimator, samples,
        the :meth:`ExceptionStats.summary` numbers, ``viol_pct_<upper>_<lower>``
        and ``viol_max_<upper>_<lower>`` per bound check, rays, seconds.
    clusters : DataFrame
        One row per cluster (:meth:`ExceptionStats.clusters` plus model,
        depth and the argmax direction's xyz), including ``supa_sum`` and
        (with a VPA estimator) ``vpa_sum``, the sums over all directions that
        give the internal form factors
        (:func:`harness.formfactor.internal_form_factors`) without a second
        ray pass.
    areas : dict or None
        With ``keep_areas``: ``directions (D, 3)``, ``order``, ``start``,
        ``end`` and one (C, D) array per estimator (``vpa_<estimator>``).
    """
    check_config(config)
    if keep_areas and mesh.n_faces > MAX_AREA_FACES and not force_areas:
        raise HarnessError(
            f"{mesh.name}: {mesh.n_faces} faces; keeping all areas is limited to "
            f"{MAX_AREA_FACES} faces (force it to override)"
        )
    t0 = time.perf_counter()
    cached = False
    if tree is None:
        from harness.hierarchy import cached_hierarchy

        tree, cached = cached_hierarchy(mesh, config.hierarchy)
    attrs = compute_attributes(mesh, tree)
    dirs = sphere_directions(config.directions.count, config.directions.method)
    D, C = len(dirs), tree.n_nodes
    est = config.vpa.estimator
    stats = ExceptionStats(attrs.A, attrs.n_faces, D, config.stats)
    areas: dict[str, np.ndarray] | None = None
    if keep_areas:
        names = [*ESTIMATORS, *([f"vpa_{est}"] if est != "none" else [])]
        areas = {k: np.empty((C, D)) for k in names}
    rays = 0
    # without areas to keep, the fused kernel computes the estimators inside the statistics
    # (bit-identical to the per-estimator arrays, see harness.stats)
    packed = pack(attrs) if areas is None else None
    bar = _progress(D, mesh.name, progress)
    for sl, vpa in _vpa_blocks(mesh, tree, dirs, config):
        block_vpa = None
        if vpa is not None:
            block_vpa, n_rays = vpa
            rays += n_rays
        if packed is not None:
            stats.add_estimators(sl.start, packed, dirs[sl], block_vpa)
        else:
            blocks = {name: f(attrs, dirs[sl]) for name, f in ESTIMATORS.items()}
            if block_vpa is not None:
                blocks["vpa"] = block_vpa
            stats.add(sl.start, blocks)
            for name, arr in blocks.items():
                areas[f"vpa_{est}" if name == "vpa" else name][:, sl] = arr
        bar.update(sl.stop - sl.start)
    bar.close()
    seconds = time.perf_counter() - t0
    summary: dict[str, Any] = {
        "model": mesh.name,
        "faces": mesh.n_faces,
        "directions": D,
        "estimator": est,
        "samples": config.vpa.samples if est != "none" else 0,
        **stats.summary(),
    }
    for row in stats.bounds().itertuples():
        summary[f"viol_pct_{row.upper}_{row.lower}"] = row.pct_violated
        summary[f"viol_max_{row.upper}_{row.lower}"] = row.max_excess
    summary.update(rays=rays, seconds=round(seconds, 3), hierarchy_cached=cached)
    clusters = stats.clusters()
    clusters.insert(0, "model", mesh.name)
    clusters.insert(2, "depth", tree.depth)
    if stats.has_dx:
        arg = clusters["dx_argmax"].to_numpy()
        xyz = np.where(arg[:, None] >= 0, dirs[np.maximum(arg, 0)], np.nan)
        pos = clusters.columns.get_loc("dx_argmax") + 1
        for k, axis in enumerate("xyz"):
            clusters.insert(pos + k, f"argmax_{axis}", xyz[:, k])
    if areas is not None:
        areas.update(directions=dirs, order=tree.order, start=tree.start, end=tree.end)
    log.info("%s: %d clusters x %d directions, %d rays, %.1f s", mesh.name, C, D, rays, seconds)
    return summary, clusters, areas


def _vpa_blocks(mesh, tree, dirs, config):
    """Yield ``(slice, (vpa, rays) or None)`` per block of directions (tqdm: off without a TTY)."""
    block = config.stats.block
    if config.vpa.estimator == "none":
        for i in range(0, len(dirs), block):
            yield slice(i, min(i + block, len(dirs))), None
        return
    from harness.vpa import vpa_blocks

    v = config.vpa
    for sl, vpa, _n_visible, rays in vpa_blocks(
        mesh, tree, dirs, estimator=v.estimator, samples=v.samples, seed=v.seed,
        threads=v.threads, block=block,
    ):  # fmt: skip
        yield sl, (vpa, rays)


def _progress(total: int, name: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=name, unit="dir", disable=None if enabled else True, leave=False)


TABLE4_LEAD = ("model", "faces", "clusters", "directions", "estimator", "samples")


def table4_frame(summaries: list[dict[str, Any]], thresholds: tuple[float, ...]) -> pd.DataFrame:
    """One row per model, Table 4 columns first (``pct_gt_<t>``, ``pct_internal_gt_<t>``, …)."""
    frame = pd.DataFrame(summaries)
    labels = [threshold_label(t) for t in thresholds]
    lead = [
        *TABLE4_LEAD,
        *(f"pct_gt_{t}" for t in labels),
        *(f"pct_internal_gt_{t}" for t in labels),
        "avg_max_all",
        "avg_max_exc",
        "max_ge16",
        "rays",
        "seconds",
    ]
    lead = [c for c in lead if c in frame.columns]
    return frame[lead + [c for c in frame.columns if c not in lead]]


def exceptions_experiment(
    config: Config,
    out_dir: str | Path | None = None,
    areas: str | Path | None = None,
    models: str | None = None,
    progress: bool = True,
) -> Path:
    """Run :func:`run_exceptions` on every model of ``config`` and write the results.

    Writes ``table4.csv``, ``clusters.csv``, ``config.json``, ``env.json`` in
    ``out_dir`` (default ``config.out_dir``), all atomically. ``areas`` (a
    ``.npz`` path) keeps every (C, D) array: one model writes exactly that
    file, several write ``<stem>_<model>.npz`` beside it. Without ``areas``,
    ``params.areas`` writes ``out_dir/areas_<model>.npz``.
    """
    from harness.envinfo import environment
    from harness.io import atomic_savez, atomic_write_csv, atomic_write_json
    from harness.models import resolve_model

    check_config(config)
    if not config.models:
        raise HarnessError(f"{config.source or config.name}: no models to run")
    params = config.params if isinstance(config.params, ExceptionsParams) else ExceptionsParams()
    out = Path(out_dir) if out_dir is not None else config.out_dir
    from dataclasses import replace

    from harness.io import unique_names

    meshes = [resolve_model(spec, models) for spec in config.models]  # load all before running
    names = unique_names([m.name for m in meshes])  # two files a/x.ply, b/x.ply: x, x-2
    meshes = [m if m.name == n else replace(m, name=n) for m, n in zip(meshes, names, strict=True)]
    want_areas = areas is not None or params.areas
    if want_areas and not params.force_areas:
        for mesh in meshes:
            if mesh.n_faces > MAX_AREA_FACES:
                raise HarnessError(
                    f"{mesh.name}: {mesh.n_faces} faces; --areas is limited to "
                    f"{MAX_AREA_FACES} faces (use --force-areas)"
                )
    summaries, frames = [], []
    for mesh in meshes:
        summary, clusters, arrays = run_exceptions(
            mesh, config, progress, keep_areas=want_areas, force_areas=params.force_areas
        )
        summaries.append(summary)
        frames.append(clusters)
        if arrays is not None:
            atomic_savez(_areas_path(areas, out, mesh.name, len(meshes)), **arrays)
    atomic_write_csv(out / "table4.csv", table4_frame(summaries, config.stats.thresholds))
    atomic_write_csv(out / "clusters.csv", pd.concat(frames, ignore_index=True))
    atomic_write_json(out / "config.json", config.to_dict())
    atomic_write_json(out / "env.json", environment())
    return out


def _areas_path(areas: str | Path | None, out: Path, model: str, n_models: int) -> Path:
    if areas is None:
        return out / f"areas_{model}.npz"
    p = Path(areas)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    return p if n_models == 1 else p.with_name(f"{p.stem}_{model}.npz")
