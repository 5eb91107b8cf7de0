"""The Table 4 pipeline: hierarchy → attributes → directions → (estimators + VPA) → stats.

:func:`run_exceptions` measures one mesh; :func:`exceptions_experiment` runs a list of
models and writes ``table4.csv``, ``clusters.csv``, ``config.json`` and ``env.json`` (and
optionally the full per-direction areas) into one folder. With ``[vpa] estimator = "none"``
no rays are traced: only the SUPA/NUPA and upper-bound statistics are computed.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.attributes import ClusterAttrs, compute_attributes
from harness.config import Config
from harness.directions import sphere_directions
from harness.errors import HarnessError
from harness.estimators import ESTIMATORS, Packed, pack
from harness.executor import EXECUTORS
from harness.io import unique_names
from harness.mesh import Mesh
from harness.stages import Stages, map_large_arrays
from harness.stats import SUM_TILE, ExceptionStats, threshold_label
from harness.tree import ClusterTree
from harness.vpa import VPA_ESTIMATORS, VpaRows, pre_order_nodes

log = logging.getLogger(__name__)

VPA_CHOICES = (*VPA_ESTIMATORS, "none")
"""``[vpa] estimator`` values: the VPA estimators, or ``none`` (no VPA)."""
CLUSTER_FORMATS = ("csv", "parquet", "none")
#: Above this many faces, keeping every (C, D) area array needs ``force_areas``.
MAX_AREA_FACES = 5000


@dataclass(frozen=True)
class ExceptionsParams:
    """``[params]`` of ``experiment = "exceptions"``.

    ``areas``: also write ``areas_<model>.npz`` with every (C, D) array (small
    models only unless ``force_areas``). ``clusters``: the per-cluster table as ``csv``,
    ``parquet`` (columnar, for million-face models) or ``none``.
    """

    areas: bool = False
    force_areas: bool = False
    clusters: str = "csv"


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
    if v.estimator not in VPA_CHOICES:
        raise HarnessError(
            f"[vpa] estimator: unknown {v.estimator!r} (one of {', '.join(VPA_CHOICES)})"
        )
    if v.samples < 1:
        raise HarnessError(f"[vpa] samples must be >= 1, got {v.samples}")
    if v.estimator in ("centroid", "exact") and v.samples != 1:
        raise HarnessError(f"[vpa] samples: the {v.estimator} estimator uses 1, got {v.samples}")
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
    p = config.params
    if isinstance(p, ExceptionsParams) and p.clusters not in CLUSTER_FORMATS:
        raise HarnessError(
            f"[params] clusters: unknown {p.clusters!r} (one of {', '.join(CLUSTER_FORMATS)})"
        )


def run_exceptions(
    mesh: Mesh,
    config: Config,
    progress: bool = True,
    *,
    tree: ClusterTree | None = None,
    keep_areas: bool = False,
    force_areas: bool = False,
    stages: Stages | None = None,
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
    stages : Stages, optional
        Records the stages (``hierarchy``, ``attributes``, ``rays_stats``, ``frame``);
        its bars replace ``progress``.

    Returns
    -------
    summary : dict
        One flat row: model, faces, clusters, directions, estimator, samples, the
        :meth:`ExceptionStats.summary` numbers, ``viol_pct_<upper>_<lower>`` and
        ``viol_max_<upper>_<lower>`` per bound check, rays (0 for ``exact``, which adds
        ``pairs_clipped``), seconds.
    clusters : DataFrame
        One row per cluster (:meth:`ExceptionStats.clusters` plus model, depth and the
        argmax direction's xyz), with ``supa_sum`` and (with a VPA estimator) ``vpa_sum``,
        the sums over all directions that give the internal form factors
        (:func:`harness.formfactor.internal_form_factors`) without a second ray pass.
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
    stages = stages if stages is not None else Stages(progress)
    info = {"model": mesh.name, "faces": mesh.n_faces}
    t0 = time.perf_counter()
    cached = False
    with stages.stage("hierarchy", **info):
        if tree is None:
            from harness.hierarchy import cached_hierarchy

            tree, cached = cached_hierarchy(mesh, config.hierarchy)
    dirs = sphere_directions(config.directions.count, config.directions.method)
    D, C = len(dirs), tree.n_nodes
    est = config.vpa.estimator
    with stages.stage("attributes", **info):
        attrs = compute_attributes(mesh, tree)
        # the statistics hold the clusters in the VPA engine's pre-order, so they read its
        # rows in place (no transposed copy of each block)
        order = pre_order_nodes(tree)
        stats = ExceptionStats(attrs.A, attrs.n_faces, D, config.stats, order)
        # without areas to keep, the fused kernel computes the estimators inside the
        # statistics (bit-identical to the per-estimator arrays, see harness.stats) from the
        # packed rows; the statistics hold A and the face counts: the rest can go
        packed = None if keep_areas else pack(attrs, order)
        if packed is not None:
            attrs = None
    areas: dict[str, np.ndarray] | None = None
    if keep_areas:
        names = [*ESTIMATORS, *([f"vpa_{est}"] if est != "none" else [])]
        areas = {k: np.empty((C, D)) for k in names}
    with (
        stages.stage("rays_stats", spinner=False, **info),
        stages.bar(
            D, f"{mesh.name}: {'exact VPA' if est == 'exact' else 'rays'} + statistics", "dir"
        ) as bar,
    ):
        rays = accumulate(
            Inputs(mesh, tree, attrs, packed, dirs), config, stats, areas=areas,
            on_block=lambda sl, r: _advance(bar, sl, r, "pairs" if est == "exact" else "rays"),
        )  # fmt: skip
    packed = None  # (the clusters table needs only the statistics)
    seconds = time.perf_counter() - t0
    with stages.stage("frame", **info):
        summary, clusters = summarize(mesh, tree, stats, dirs, config, rays, seconds, cached)
    if areas is not None:
        areas.update(directions=dirs, order=tree.order, start=tree.start, end=tree.end)
    log.info("%s: %d clusters x %d directions, %d rays, %.1f s", mesh.name, C, D, rays, seconds)
    return summary, clusters, areas


def _advance(bar, sl: slice, rays: int, unit: str = "rays") -> None:
    """Move a directions bar on by one block; postfix: rays (``exact``: pairs clipped) / s."""
    bar.update(sl.stop - sl.start)
    bar.set_postfix_str(f"{rays / max(bar.format_dict['elapsed'], 1e-9) / 1e6:.2f} M {unit}/s")


@dataclass(frozen=True)
class Inputs:
    """What :func:`accumulate` traces and evaluates: the model, its hierarchy, the
    estimators' attributes (``attrs`` for the public estimators, or ``packed`` for the
    fused kernel; the other None) and the (D, 3) directions."""

    mesh: Mesh
    tree: ClusterTree
    attrs: ClusterAttrs | None
    packed: Packed | None
    dirs: np.ndarray


def accumulate(
    inputs: Inputs,
    config: Config,
    stats: ExceptionStats,
    j0: int = 0,
    j1: int | None = None,
    *,
    areas: dict[str, np.ndarray] | None = None,
    on_block: Callable[[slice, int], None] | None = None,
    on_tile: Callable[[int], None] | None = None,
    stats_threads: int | None = None,
) -> int:
    """Rays and statistics of directions ``j0..j1-1`` into ``stats``; returns the rays cast.

    The VPA (``config.vpa.estimator``, through :func:`harness.vpa.vpa_blocks`) of direction
    blocks of ``config.stats.block``; the statistics of block j run on their own thread
    while the rays of block j + 1 are traced, blocks reaching ``stats`` one at a time in
    direction order. With ``inputs.packed`` the fused kernel computes the estimators and
    reads the engine's rows in place (:class:`harness.vpa.VpaRows`; ``stats.order`` must be
    :func:`harness.vpa.pre_order_nodes`); otherwise ``inputs.attrs`` gives the public
    estimators, written into ``areas`` (name -> (C, D)). ``on_block(slice, rays so far)``
    follows each block (main thread); ``on_tile(t)`` follows the statistics of every sum
    tile ``t`` that ends in the range, and of its last direction (statistics thread; blocks
    are cut at tile ends for it). ``stats_threads``: the threads of the statistics' parallel
    kernels (default numba's; a Dask task sharing the cores gives its share).
    """
    j1 = len(inputs.dirs) if j1 is None else j1
    sink = _Sink(inputs, config.vpa.estimator, stats, areas, on_tile, j1)
    rays = 0
    pending: list[Future] = []

    def wait() -> None:  # the statistics of the previous block are done
        while pending:
            pending.pop().result()

    init = (numba_threads, (stats_threads,)) if stats_threads else (None, ())
    with ThreadPoolExecutor(1, "stats", *init) as pool:
        # the engine writes each block into the arrays of the previous one, after ``wait``
        blocks = _vpa_blocks(
            inputs.mesh, inputs.tree, inputs.dirs, config, j0, j1, wait, inputs.packed is not None
        )
        for sl, vpa in blocks:
            block_vpa = None
            if vpa is not None:
                block_vpa, n_rays = vpa
                rays += n_rays
            wait()
            pending.append(pool.submit(sink.add_block, sl, block_vpa))
            if on_block is not None:
                on_block(sl, rays)
        wait()
    return rays


def numba_threads(n: int) -> None:
    """Run this thread's numba-parallel loops on ``n`` threads (at most numba's pool)."""
    import numba

    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))


@dataclass
class _Sink:
    """Feeds the blocks of :func:`accumulate` to the statistics (and ``areas``), cut at the
    sum tiles' ends when ``on_tile`` is given."""

    inputs: Inputs
    estimator: str
    stats: ExceptionStats
    areas: dict[str, np.ndarray] | None
    on_tile: Callable[[int], None] | None
    j1: int

    def add(self, sl: slice, block_vpa: np.ndarray | None) -> None:
        dirs = self.inputs.dirs[sl]
        if self.inputs.packed is not None:
            self.stats.add_estimators(sl.start, self.inputs.packed, dirs, block_vpa)
            return
        blocks = {name: f(self.inputs.attrs, dirs) for name, f in ESTIMATORS.items()}
        if block_vpa is not None:
            blocks["vpa"] = block_vpa
        self.stats.add(sl.start, blocks)
        if self.areas is not None:
            for name, arr in blocks.items():
                self.areas[f"vpa_{self.estimator}" if name == "vpa" else name][:, sl] = arr

    def add_block(self, sl: slice, block_vpa: np.ndarray | None) -> None:
        if self.on_tile is None:
            self.add(sl, block_vpa)
            return
        tile = SUM_TILE
        cuts = [sl.start, *range((sl.start // tile + 1) * tile, sl.stop, tile), sl.stop]
        for a, b in itertools.pairwise(cuts):
            part = block_vpa
            if isinstance(block_vpa, VpaRows) and len(cuts) > 2:
                part = block_vpa.part(a - sl.start, b - sl.start)
            elif block_vpa is not None and len(cuts) > 2:
                part = block_vpa[:, a - sl.start : b - sl.start]
            self.add(slice(a, b), part)
            if b % tile == 0 or b == self.j1:
                self.on_tile((b - 1) // tile)


def summarize(
    mesh: Mesh,
    tree: ClusterTree,
    stats: ExceptionStats,
    dirs: np.ndarray,
    config: Config,
    rays: int,
    seconds: float,
    cached: bool,
) -> tuple[dict[str, Any], pd.DataFrame]:
    """The ``table4.csv`` row and the clusters table of one model's finished statistics."""
    est = config.vpa.estimator
    numbers, bounds, clusters = stats.frames()
    summary: dict[str, Any] = {
        "model": mesh.name,
        "faces": mesh.n_faces,
        "directions": len(dirs),
        "estimator": est,
        "samples": config.vpa.samples if est != "none" else 0,
        **numbers,
    }
    for row in bounds.itertuples():
        summary[f"viol_pct_{row.upper}_{row.lower}"] = row.pct_violated
        summary[f"viol_max_{row.upper}_{row.lower}"] = row.max_excess
    # the exact estimator traces no rays; its work is the (face, occluder) pairs it clips
    summary.update(rays=0 if est == "exact" else rays)
    if est == "exact":
        summary["pairs_clipped"] = rays
    summary.update(seconds=round(seconds, 3), hierarchy_cached=cached)
    return summary, _cluster_frame(clusters, stats.has_dx, mesh, tree, dirs)


def _cluster_frame(
    clusters: pd.DataFrame, has_dx: bool, mesh: Mesh, tree: ClusterTree, dirs: np.ndarray
) -> pd.DataFrame:
    """The clusters table: the statistics' columns (``clusters``, with Δx columns if
    ``has_dx``), model, depth, the argmax direction (NaN where there is none, argmax -1)."""
    clusters.insert(0, "model", mesh.name)
    clusters.insert(2, "depth", tree.depth)
    if has_dx:
        arg = clusters["dx_argmax"].to_numpy()
        pos = clusters.columns.get_loc("dx_argmax") + 1
        for k, (name, (table, _)) in enumerate(argmax_columns(dirs).items()):
            clusters.insert(pos + k, name, table.take(arg))
    return clusters


def argmax_columns(dirs: np.ndarray) -> dict[str, tuple[np.ndarray, str]]:
    """The clusters table's ``argmax_x/y/z``: each the directions' coordinate (NaN appended,
    for argmax −1) at ``dx_argmax`` (the ``by_index`` of :func:`harness.io.atomic_write_csv`)."""
    with_nan = np.vstack([dirs, np.full(3, np.nan)]).T
    return {f"argmax_{axis}": (with_nan[k], "dx_argmax") for k, axis in enumerate("xyz")}


def _vpa_blocks(mesh, tree, dirs, config, j0, j1, reuse, pre_order):
    """Yield ``(slice, (vpa, rays) or None)`` per block of directions ``j0..j1-1`` (``reuse``,
    ``pre_order``: see :func:`harness.vpa.vpa_blocks`)."""
    block = config.stats.block
    if config.vpa.estimator == "none":
        for i in range(j0, j1, block):
            yield slice(i, min(i + block, j1)), None
        return
    from harness.vpa import vpa_blocks

    v = config.vpa
    for sl, vpa, _n_visible, rays in vpa_blocks(
        mesh, tree, dirs[j0:j1], estimator=v.estimator, samples=v.samples, seed=v.seed,
        threads=v.threads, block=block, reuse=reuse, pre_order=pre_order,
    ):  # fmt: skip
        yield slice(j0 + sl.start, j0 + sl.stop), (vpa, rays)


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
        "pairs_clipped",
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
    stages: Stages | None = None,
    *,
    executor: str = "local",
    scheduler: str | None = None,
    workers: int = 2,
) -> Path:
    """Run :func:`run_exceptions` on every model of ``config`` and write the results.

    Writes ``table4.csv``, ``clusters.csv`` (``params.clusters``: or ``clusters.parquet``,
    or none), ``config.json``, ``env.json`` in ``out_dir`` (default ``config.out_dir``),
    all atomically. ``areas`` (a ``.npz`` path) keeps every (C, D) array: one model writes
    exactly that file, several write ``<stem>_<model>.npz`` beside it. Without ``areas``,
    ``params.areas`` writes ``out_dir/areas_<model>.npz``. ``stages`` records every
    stage (``load`` and ``write`` besides those of :func:`run_exceptions`).

    ``executor="dask"`` runs each model's directions on Dask workers
    (:mod:`harness.executor`; ``scheduler`` an address, else a ``LocalCluster`` of
    ``workers``), with the same results; with several models it runs them as a
    restart-safe collection (:func:`harness.executor.run_collection`).
    """
    from harness.envinfo import environment
    from harness.io import atomic_savez, atomic_write_csv, atomic_write_json

    check_config(config)
    map_large_arrays()  # (freed block arrays go back to the system)
    if not config.models:
        raise HarnessError(f"{config.source or config.name}: no models to run")
    if executor not in EXECUTORS:
        raise HarnessError(f"--executor {executor!r}: must be one of {', '.join(EXECUTORS)}")
    if scheduler and executor != "dask":
        raise HarnessError("--scheduler needs --executor dask")
    params = config.params if isinstance(config.params, ExceptionsParams) else ExceptionsParams()
    out = Path(out_dir) if out_dir is not None else config.out_dir
    stages = stages if stages is not None else Stages(progress)
    want_areas = areas is not None or params.areas
    if executor == "dask":
        if want_areas:
            raise HarnessError("--areas needs --executor local")
        from harness.executor import run_collection

        run_collection(config, out, models, stages, scheduler=scheduler, workers=workers)
        atomic_write_json(out / "config.json", config.to_dict())
        atomic_write_json(out / "env.json", environment())
        return out
    meshes = []
    for spec in config.models:  # load all before running
        with stages.stage("load", model=spec) as row:
            meshes.append(load_for_run(spec, models))
            row["faces"] = meshes[-1].n_faces
    names = unique_names([m.name for m in meshes])  # two files a/x.ply, b/x.ply: x, x-2
    meshes = [m if m.name == n else replace(m, name=n) for m, n in zip(meshes, names, strict=True)]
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
            mesh, config, progress, keep_areas=want_areas, force_areas=params.force_areas,
            stages=stages,
        )  # fmt: skip
        summaries.append(summary)
        frames.append(clusters)
        if arrays is not None:
            atomic_savez(_areas_path(areas, out, mesh.name, len(meshes)), **arrays)
    with stages.stage("write", faces=sum(m.n_faces for m in meshes)):
        atomic_write_csv(out / "table4.csv", table4_frame(summaries, config.stats.thresholds))
        dirs = sphere_directions(config.directions.count, config.directions.method)
        write_clusters(out, frames, params.clusters, dirs)
        atomic_write_json(out / "config.json", config.to_dict())
        atomic_write_json(out / "env.json", environment())
    return out


def load_for_run(spec: str, models: str | None = None, check: bool = True) -> Mesh:
    """:func:`harness.models.resolve_model` with the face geometry the stages use computed."""
    from harness.models import resolve_model

    mesh = resolve_model(spec, models, check)
    _ = mesh.triangles, mesh.area_normals, mesh.areas, mesh.centroids
    return mesh


def write_clusters(out: Path, frames: list[pd.DataFrame], fmt: str, dirs: np.ndarray) -> None:
    """The clusters tables of the models, concatenated, as ``out/clusters.csv`` (``csv``) or
    ``out/clusters.parquet`` (``parquet``), atomically; ``none`` writes nothing. A clusters
    file of the other format left in ``out`` by an earlier run is removed. ``dirs``, the
    (D, 3) directions: the CSV's argmax columns are formatted once per direction
    (:func:`argmax_columns`)."""
    from harness.io import atomic_path, atomic_write_csv

    for other in CLUSTER_FORMATS:
        if other not in (fmt, "none"):
            (out / f"clusters.{other}").unlink(missing_ok=True)
    if fmt == "none":
        return
    frame = pd.concat(frames, ignore_index=True) if len(frames) != 1 else frames[0]
    if fmt == "csv":
        by_index = argmax_columns(dirs) if "dx_argmax" in frame else None
        atomic_write_csv(out / "clusters.csv", frame, by_index)
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    with atomic_path(out / "clusters.parquet", suffix=".parquet") as tmp:
        pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), tmp)


def _areas_path(areas: str | Path | None, out: Path, model: str, n_models: int) -> Path:
    if areas is None:
        return out / f"areas_{model}.npz"
    p = Path(areas)
    if p.suffix != ".npz":
        p = p.with_name(p.name + ".npz")
    return p if n_models == 1 else p.with_name(f"{p.stem}_{model}.npz")
