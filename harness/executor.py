"""Table 4 beyond one process: direction ranges as Dask tasks, merged bit for bit.

:func:`run_exceptions_dask` measures one model on a :class:`distributed.Client`. The
directions are cut into ranges of whole sum tiles (:data:`harness.stats.SUM_TILE`); each
range is one task, :func:`run_range`, that loads the model and its cached hierarchy itself
(from the shared file system: the driver sends a path and the config, never an array),
traces the VPA of its directions with the engine the config names (through
:func:`harness.vpa.vpa_blocks`, so any estimator it dispatches to runs the same way) and
returns its mergeable statistics (:meth:`~harness.stats.ExceptionStats.state`) and one sum
per tile. The driver computes the packed attributes once (it needs their areas and face
counts too) and leaves them in a file of the cache for the run (:func:`save_prepared`): the
workers read them instead of each computing them again. One range per worker; the tile
sums never reach the driver: a chain of :func:`fold_tiles` tasks adds them in tile order on
the workers that hold them, passing on only the running total. The driver merges the
states as tasks finish and takes the chain's total, so ``table4.csv`` and the clusters
table equal a local run's bit for bit. Each worker loads the mesh while the driver builds
the hierarchy (:func:`load_mesh`) and keeps the last model it prepared (mesh, tree, packed
attributes), so its later ranges of the same model skip the loading. Each task returns
its phases' wall and CPU seconds, recorded as ``task_prepare`` and ``task_rays_stats``
stages beside the driver's own (``workers_ready``, ``merge``: the states merged and the
tile sums' total awaited, ``workers_close``).

Workers need the same file system at the same paths and ``harness`` installed, as for
sweeps (:mod:`harness.sweep`); the driver's ``HARNESS_*`` variables are passed to each task
with the model search path and the cache root made absolute.
"""

from __future__ import annotations

import logging
import math
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from harness.config import Config
from harness.errors import HarnessError
from harness.estimators import NupaPlan, Packed
from harness.mesh import Mesh
from harness.stages import Stages, map_large_arrays
from harness.stats import SUM_TILE, ExceptionStats

log = logging.getLogger(__name__)

EXECUTORS = ("local", "dask")
"""Where a Table 4 run or a sweep runs: this process, or a Dask cluster."""


@dataclass(frozen=True)
class RangeTask:
    """One task: directions ``j0..j1-1`` of the model ``spec`` (a path or procedural name)."""

    spec: str
    config: Config
    j0: int
    j1: int
    env: dict[str, str]
    prepared: str | None = None
    """The driver's :func:`save_prepared` file (None: the worker computes the attributes)."""


def direction_ranges(n_directions: int, parts: int) -> list[tuple[int, int]]:
    """Up to ``parts`` contiguous ranges of whole sum tiles covering the directions."""
    tiles = math.ceil(n_directions / SUM_TILE)
    per = max(1, math.ceil(tiles / max(1, parts)))
    return [(t * SUM_TILE, min(n_directions, (t + per) * SUM_TILE)) for t in range(0, tiles, per)]


_PREPARED: dict[tuple, tuple] = {}
_MESHES: dict[str, Mesh] = {}


def load_mesh(spec: str, env: dict[str, str]) -> None:
    """Load the model ``spec`` into this worker (the last one kept): the driver sends this
    task to every worker before it builds the hierarchy, so the workers read the mesh
    meanwhile and their ranges start from the tree. The driver has checked the mesh and
    logged its warnings: the worker does not check it again."""
    from harness.pipeline import load_for_run

    os.environ.update(env)
    if spec not in _MESHES:
        _MESHES.clear()
        _MESHES[spec] = load_for_run(spec, check=False)


_PLAN_ARRAYS = ("units", "tasks", "top", "slot_row", "row_inner")


def save_prepared(path: Path, packed: Packed, A: np.ndarray, n_faces: np.ndarray) -> bool:
    """Write the packed attributes (in pre-order) and the clusters' areas and face counts
    for the workers (:func:`load_prepared`), atomically and uncompressed; False (and
    nothing written) where the cache cannot be written: the workers then compute them."""
    from harness.io import atomic_savez

    plan = {f"plan_{k}": getattr(packed.plan, k) for k in _PLAN_ARRAYS}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_savez(
            path, False, rows=packed.rows, face_area_normals=packed.face_area_normals,
            order=packed.order, height=np.int64(packed.plan.height), A=A, n_faces=n_faces,
            **plan,
        )  # fmt: skip
    except OSError as exc:
        log.warning("cache %s unusable (%s); each worker computes the attributes", path, exc)
        return False
    return True


def load_prepared(path: str | Path) -> tuple[Packed, np.ndarray, np.ndarray]:
    """The :class:`~harness.estimators.Packed` attributes, areas and face counts that
    :func:`save_prepared` wrote (the same arrays, bit for bit)."""
    with np.load(path) as z:
        plan = NupaPlan(**{k: z[f"plan_{k}"] for k in _PLAN_ARRAYS}, height=int(z["height"]))
        packed = Packed(z["rows"], z["face_area_normals"], plan, z["order"])
        return packed, z["A"], z["n_faces"]


def _prepare(spec: str, config: Config, prepared: str | None):
    """Mesh, tree, packed attributes, areas and face counts of ``spec`` (the last one kept);
    the attributes from the ``prepared`` file if it is given and readable."""
    from harness.attributes import compute_attributes
    from harness.estimators import pack
    from harness.hierarchy import cached_hierarchy
    from harness.vpa import pre_order_nodes

    key = (spec, config.hierarchy, os.environ.get("HARNESS_CACHE_DIR"), prepared)
    if key not in _PREPARED:
        _PREPARED.clear()
        map_large_arrays()  # (as the driver: freed block arrays go back to the system)
        load_mesh(spec, {})
        mesh = _MESHES[spec]
        tree, _ = cached_hierarchy(mesh, config.hierarchy)
        try:
            if prepared is None:
                raise OSError("no file")
            _PREPARED[key] = (mesh, tree, *load_prepared(prepared))
        except (OSError, KeyError, ValueError):
            attrs = compute_attributes(mesh, tree)
            order = pre_order_nodes(tree)  # the statistics' order (pipeline.accumulate)
            _PREPARED[key] = (mesh, tree, pack(attrs, order), attrs.A, attrs.n_faces)
    return _PREPARED[key]


def run_range(task: RangeTask) -> dict[str, Any]:
    """The statistics of one direction range (runs on a worker).

    Returns
    -------
    dict
        ``j0``, ``j1``, ``state`` (:meth:`ExceptionStats.state`), ``tiles`` (tile index ->
        (C, SUM_COLUMNS) sums), ``rays``, ``seconds``, ``phases`` (``prepare`` and
        ``rays_stats``: (wall, process CPU) seconds).
    """
    from harness.directions import sphere_directions
    from harness.pipeline import Inputs, accumulate

    os.environ.update(task.env)
    t0, c0 = time.perf_counter(), time.process_time()
    mesh, tree, packed, A, n_faces = _prepare(task.spec, task.config, task.prepared)
    t1, c1 = time.perf_counter(), time.process_time()
    cfg = task.config
    dirs = sphere_directions(cfg.directions.count, cfg.directions.method)
    stats = ExceptionStats(A, n_faces, len(dirs), cfg.stats, packed.order)
    tiles: dict[int, np.ndarray] = {}

    def on_tile(t: int) -> None:
        tiles[t] = stats.take_tile_sums()

    inputs = Inputs(mesh, tree, None, packed, dirs)
    rays = accumulate(
        inputs, cfg, stats, task.j0, task.j1, on_tile=on_tile, stats_threads=cfg.vpa.threads
    )
    t2, c2 = time.perf_counter(), time.process_time()
    return {
        "j0": task.j0,
        "j1": task.j1,
        "state": stats.state(),
        "tiles": tiles,
        "rays": rays,
        "seconds": time.perf_counter() - t0,
        "phases": {"prepare": (t1 - t0, c1 - c0), "rays_stats": (t2 - t1, c2 - c1)},
    }


def range_summary(res: dict[str, Any]) -> dict[str, Any]:
    """What the driver needs of a :func:`run_range` result: all but its tile sums."""
    return {k: v for k, v in res.items() if k != "tiles"}


def fold_tiles(acc: np.ndarray | None, res: dict[str, Any]) -> np.ndarray:
    """Add the tile sums of ``res`` to ``acc`` (None: zeros), in tile order.

    Chained over the ranges in direction order, this is the driver's own sum of every tile
    in tile order (:meth:`~harness.stats.ExceptionStats.add_tile_sums` from zero), bit for
    bit; it runs where ``res`` is, so only the running total moves between workers.
    """
    tiles = res["tiles"]
    first = next(iter(tiles.values()))
    acc = np.zeros_like(first) if acc is None else acc.copy()
    for t in sorted(tiles):
        acc += tiles[t]
    return acc


def run_exceptions_dask(
    spec: str,
    mesh: Mesh,
    config: Config,
    client: Any,
    stages: Stages,
    *,
    hierarchy: Future | None = None,
) -> tuple[dict[str, Any], pd.DataFrame]:
    """:func:`harness.pipeline.run_exceptions` with the directions spread over ``client``'s
    workers; the same summary row and clusters table, bit for bit (``seconds`` aside).

    Parameters
    ----------
    spec : str
        What the workers load: an absolute path or a ``procedural:`` name.
    mesh : Mesh
        The same model, loaded by the driver (for the hierarchy cache and the tables).
    hierarchy : Future, optional
        Of :func:`harness.hierarchy.cached_hierarchy` of ``mesh``, already started (the
        ``hierarchy`` stage then waits for it).
    """
    import uuid

    from harness.cache import cache_path
    from harness.pipeline import check_config

    check_config(config)
    path = cache_path("dask", f"{uuid.uuid4().hex}.npz")  # this run's, removed at its end
    try:
        return _run_model(spec, mesh, config, client, stages, hierarchy, path)
    finally:
        path.unlink(missing_ok=True)


def _run_model(spec, mesh, config, client, stages, hierarchy, prepared: Path):
    """:func:`run_exceptions_dask` with ``prepared`` the file for :func:`save_prepared`."""
    from distributed import as_completed

    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.estimators import pack
    from harness.hierarchy import cached_hierarchy
    from harness.pipeline import summarize
    from harness.sweep import job_environment, silence_dask
    from harness.vpa import pre_order_nodes

    info = {"model": mesh.name, "faces": mesh.n_faces}
    t0 = time.perf_counter()
    env = job_environment()
    # the workers load the mesh while the hierarchy is built here (the futures are held to
    # the end: a released future's task is cancelled)
    workers = list(client.scheduler_info().get("workers", {}))
    preload = [client.submit(load_mesh, spec, env, workers=[w], pure=False) for w in workers]
    with stages.stage("hierarchy", **info):  # built here once; the workers read the cache
        if hierarchy is not None:
            tree, cached = hierarchy.result()
        else:
            tree, cached = cached_hierarchy(mesh, config.hierarchy)
    dirs = sphere_directions(config.directions.count, config.directions.method)
    with stages.stage("attributes", **info):  # once here: the workers read the file
        attrs = compute_attributes(mesh, tree)
        order = pre_order_nodes(tree)
        stats = ExceptionStats(attrs.A, attrs.n_faces, len(dirs), config.stats, order)
        saved = save_prepared(prepared, pack(attrs, order), attrs.A, attrs.n_faces)
        del attrs
    n_workers = max(1, len(workers))
    tasks = [
        RangeTask(spec, config, j0, j1, env, str(prepared) if saved else None)
        for j0, j1 in direction_ranges(len(dirs), n_workers)
    ]
    rays = 0
    with (
        stages.stage("rays_stats", spinner=False, **info, tasks=len(tasks), workers=n_workers),
        stages.bar(
            len(dirs), f"{mesh.name}: rays + statistics ({n_workers} workers)", "dir"
        ) as bar,
    ):
        # the tile sums stay on the workers: a chain of fold_tiles in range order adds them
        # where they are; the driver gathers the states and the chain's total
        ranges = [client.submit(run_range, t, pure=False) for t in tasks]
        futures = [client.submit(range_summary, r, pure=False) for r in ranges]
        total = None
        for r in ranges:
            total = client.submit(fold_tiles, total, r, pure=False)
        merge = {"stage": "merge", **info, "wall_s": 0.0, "cpu_s": 0.0}
        try:
            for fut in as_completed(futures):
                res = fut.result()
                _record_phases(stages, res, info)
                w0, c0 = time.perf_counter(), time.process_time()
                stats.merge(res["state"])
                rays += res["rays"]
                bar.update(res["j1"] - res["j0"])
                del res
                _add_time(merge, w0, c0)
            w0, c0 = time.perf_counter(), time.process_time()
            stats.add_tile_sums(total.result())
            _add_time(merge, w0, c0)
            stages.rows.append(merge)
        except BaseException:
            silence_dask()  # the one-line message is the user's; no scheduler noise
            client.cancel([*preload, *ranges, *futures, total])
            raise
        del preload, ranges, futures, total
    if not stats.complete:
        raise HarnessError(f"{mesh.name}: the tasks did not cover every direction")
    seconds = time.perf_counter() - t0
    with stages.stage("frame", **info):
        return summarize(mesh, tree, stats, dirs, config, rays, seconds, cached)


def _add_time(row: dict[str, Any], w0: float, c0: float) -> None:
    """Add the wall and CPU seconds since ``w0``, ``c0`` to ``row``."""
    row["wall_s"] += time.perf_counter() - w0
    row["cpu_s"] += time.process_time() - c0


def _record_phases(stages: Stages, res: dict[str, Any], info: dict[str, Any]) -> None:
    """A finished task's phases as stages ``task_<phase>`` (wall, its worker's CPU)."""
    for phase, (wall, cpu) in res["phases"].items():
        stages.rows.append(
            {"stage": f"task_{phase}", **info, "directions": f"{res['j0']}-{res['j1'] - 1}",
             "wall_s": wall, "cpu_s": cpu, "cores": cpu / wall if wall > 0 else float("nan")}
        )  # fmt: skip


def _worker_spec(spec: str, models: str | None) -> str:
    """What a worker loads for ``spec``: its absolute path, or the ``procedural:`` name."""
    from harness.models import find_model, search_path

    if spec.startswith("procedural:"):
        return spec
    path = find_model(spec, models)
    if path is None:
        where = ", ".join(str(p) for p in search_path(models))
        raise HarnessError(f"{spec}: model not found (searched {where}; set HARNESS_MODEL_PATH)")
    return str(path.resolve())


def _run_key(config: Config) -> dict[str, Any]:
    """What a finished model's result depends on: the config without models, name, out."""
    import json

    d = {k: v for k, v in config.to_dict().items() if k not in ("models", "name", "out", "source")}
    return json.loads(json.dumps(d, sort_keys=True, default=str))  # as done.json reads back


def run_collection(
    config: Config,
    out: Path,
    models: str | None,
    stages: Stages,
    *,
    scheduler: str | None = None,
    workers: int = 2,
) -> None:
    """Every model of ``config`` on Dask workers (one model's directions at a time).

    One model writes ``out/table4.csv`` and its clusters table as a local run does. Several
    form a restart-safe collection: each model writes ``out/models/<name>/table4.csv``, its
    clusters table and, last, ``done.json`` (with the settings); a model whose ``done.json``
    matches the settings is not run again; ``out/table4.csv``, one row per finished model in
    the order given, is rewritten after each model.
    """
    import json

    from harness.directions import sphere_directions
    from harness.io import atomic_write_csv, atomic_write_json
    from harness.pipeline import ExceptionsParams, load_for_run, table4_frame, write_clusters

    params = config.params if isinstance(config.params, ExceptionsParams) else ExceptionsParams()
    specs = [(spec, _worker_spec(spec, models)) for spec in config.models]
    names = [s.split(":", 1)[1] if s.startswith("procedural:") else Path(w).stem for s, w in specs]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise HarnessError(f"models: several files named {', '.join(dup)} (rename one)")
    key = _run_key(config)
    thresholds = config.stats.thresholds
    dirs = sphere_directions(config.directions.count, config.directions.method)
    from harness.sweep import dask_client

    # one model: the driver reads it and builds its hierarchy while the cluster starts
    # (``load`` and ``hierarchy`` are the waits after; the contraction releases the GIL)
    first = tree = None
    if len(specs) == 1:
        from harness.hierarchy import cached_hierarchy

        pool = ThreadPoolExecutor(1, thread_name_prefix="load")
        first = pool.submit(load_for_run, specs[0][1])
        tree = pool.submit(lambda: cached_hierarchy(first.result(), config.hierarchy))
        pool.shutdown(wait=False)

    def finished(folder: Path) -> bool:
        done = folder / "done.json"
        return done.is_file() and json.loads(done.read_text()).get("settings") == key

    folders = [out] if len(specs) == 1 else [out / "models" / name for name in names]
    todo = [i for i, f in enumerate(folders) if len(specs) == 1 or not finished(f)]
    closing: list[Future] = []
    with ExitStack() as cluster:
        # the local cluster's warnings are kept (no Ctrl-C noise to hide here)
        with stages.stage("workers_ready", workers=workers):
            client = cluster.enter_context(dask_client(workers, scheduler, logging.WARNING))

        def run_one(spec: str, wspec: str, folder: Path, last: bool) -> None:
            """Load, run on the workers and write one model's tables into ``folder``."""
            with stages.stage("load", model=spec) as row:
                mesh = first.result() if first is not None else load_for_run(wspec)
                row["faces"] = mesh.n_faces
            summary, frame = run_exceptions_dask(
                wspec, mesh, config, client, stages, hierarchy=tree
            )
            if last:  # the workers are done: the cluster closes while the tables are written
                closer = ThreadPoolExecutor(1, thread_name_prefix="close")
                closing.append(closer.submit(cluster.close))
                closer.shutdown(wait=False)
            with stages.stage("write", faces=mesh.n_faces):
                atomic_write_csv(folder / "table4.csv", table4_frame([summary], thresholds))
                write_clusters(folder, [frame], params.clusters, dirs)

        try:
            if len(specs) == 1:
                run_one(*specs[0], out, True)
            else:
                rows = []
                for i, ((spec, wspec), name) in enumerate(zip(specs, names, strict=True)):
                    folder, done = folders[i], folders[i] / "done.json"
                    if i not in todo:
                        log.info("%s: finished earlier, not run again", name)
                        rows.append(pd.read_csv(folder / "table4.csv"))
                        continue
                    done.unlink(missing_ok=True)
                    run_one(spec, wspec, folder, i == todo[-1])
                    atomic_write_json(done, {"model": spec, "settings": key})
                    rows.append(pd.read_csv(folder / "table4.csv"))
                    atomic_write_csv(out / "table4.csv", pd.concat(rows, ignore_index=True))
                atomic_write_csv(out / "table4.csv", pd.concat(rows, ignore_index=True))
        except BaseException:  # a close under way ends first (the exit closes nothing twice)
            for fut in closing:
                fut.exception()
            raise
        with stages.stage("workers_close", workers=workers):
            for fut in closing:
                fut.result()
            cluster.close()
