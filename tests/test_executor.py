"""Table 4 on Dask workers: the same bits as a local run, collections restart-safe."""

from __future__ import annotations

import itertools
import json
import os
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from harness.cache import cache_root
from harness.cli import main
from harness.config import Config
from harness.executor import (
    _prepare,
    direction_ranges,
    load_prepared,
    save_prepared,
)
from harness.stats import SUM_TILE

ARGS = ["--directions", "100", "-q"]


@pytest.fixture(scope="module")
def scheduler():
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:  # fmt: skip
        yield cluster.scheduler_address


def _table(path):
    return pd.read_csv(path).drop(columns=["seconds", "hierarchy_cached"])


def test_direction_ranges_are_whole_tiles():
    for n, parts in ((100, 4), (484, 4), (484, 1), (5, 3), (32, 2)):
        r = direction_ranges(n, parts)
        assert r[0][0] == 0 and r[-1][1] == n and len(r) <= parts
        assert all(a % SUM_TILE == 0 and b > a for a, b in r)
        assert all(b == c for (_, b), (c, _) in itertools.pairwise(r))


def test_dask_run_is_bit_identical_to_local(tmp_path, scheduler):
    """Two workers, the directions in two tasks of two tiles each (tiles of 32; the last
    partial; the tile sums chained on the workers), a local run with another block size:
    table4.csv (timings aside) and clusters.csv byte for byte."""
    local, dask = tmp_path / "local", tmp_path / "dask"
    model = ["procedural:teacup", "--estimator", "stratified", "--samples", "2"]
    assert main(["exceptions", *model, *ARGS, "--block", "13", "--out", str(local)]) == 0
    dask_args = ["--out", str(dask), "--executor", "dask", "--scheduler", scheduler]
    profile = tmp_path / "profile.csv"
    assert main(["exceptions", *model, *ARGS, *dask_args, "--profile", str(profile)]) == 0
    a, b = _table(local / "table4.csv"), _table(dask / "table4.csv")
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert a["rays"].iloc[0] > 0 and a["n_gt_0"].iloc[0] > 0
    assert (local / "clusters.csv").read_bytes() == (dask / "clusters.csv").read_bytes()
    # each task's phases are stages; the run's attributes file is gone after it
    stages = pd.read_csv(profile)
    for phase in ("task_prepare", "task_rays_stats"):
        rows = stages[stages["stage"] == phase]
        assert sorted(rows["directions"]) == ["0-63", "64-99"] and (rows["cpu_s"] > 0).all()
    assert not list((cache_root() / "dask").glob("*"))


def test_prepared_attributes_are_read_back_by_the_workers(tmp_path):
    """The driver's file holds the packed attributes bit for bit, and a worker's preparation
    takes them from it (a file with altered rows gives the altered rows) instead of
    computing them; an unwritable cache writes nothing (the workers then compute)."""
    config = Config(experiment="exceptions", name="t")
    mesh, tree, packed, A, n_faces = _prepare("procedural:teacup", config, None)
    path = tmp_path / "p.npz"
    assert save_prepared(path, packed, A, n_faces)
    back, A2, n2 = load_prepared(path)
    for x, y in ((back.rows, packed.rows), (back.face_area_normals, packed.face_area_normals),
                 (back.order, packed.order), (A2, A), (n2, n_faces),
                 *zip(back.plan.arrays(), packed.plan.arrays(), strict=True)):  # fmt: skip
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert back.plan.height == packed.plan.height and back.n_clusters == tree.n_nodes
    altered = tmp_path / "altered.npz"
    assert save_prepared(altered, replace(packed, rows=packed.rows * 2.0), A, n_faces)
    rows = _prepare("procedural:teacup", config, str(altered))[2].rows
    assert np.array_equal(rows, packed.rows * 2.0) and mesh.n_faces == tree.n_faces
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert not save_prepared(blocked / "p.npz", packed, A, n_faces)


def test_exact_estimator_runs_distributed_the_same(tmp_path, scheduler):
    """The exact estimator reaches the workers through the same block task: two tiles, two
    tasks, the local run's clusters.csv byte for byte."""
    local, dask = tmp_path / "local", tmp_path / "dask"
    model = ["procedural:teacup", "--directions", "64", "--estimator", "exact", "-q"]
    assert main(["exceptions", *model, "--out", str(local)]) == 0
    dask_args = ["--out", str(dask), "--executor", "dask", "--scheduler", scheduler]
    assert main(["exceptions", *model, *dask_args]) == 0
    pd.testing.assert_frame_equal(
        _table(local / "table4.csv"), _table(dask / "table4.csv"), check_exact=True
    )
    assert (local / "clusters.csv").read_bytes() == (dask / "clusters.csv").read_bytes()


def test_collection_restart_safe_and_columnar(tmp_path, scheduler):
    """Two models: one row each; a rerun redoes only the model without a done.json; parquet
    clusters equal the CSV ones."""
    out = tmp_path / "c"
    cmd = ["exceptions", "procedural:teacup", "procedural:sawtooth", *ARGS, "--out", str(out),
           "--executor", "dask", "--scheduler", scheduler, "--clusters", "parquet"]  # fmt: skip
    assert main(cmd) == 0
    t = pd.read_csv(out / "table4.csv")
    assert t["model"].tolist() == ["teacup", "sawtooth"]
    files = {m: out / "models" / m / "table4.csv" for m in ("teacup", "sawtooth")}
    before = {m: p.stat().st_mtime_ns for m, p in files.items()}
    (out / "models" / "sawtooth" / "done.json").unlink()
    assert main(cmd) == 0
    assert files["teacup"].stat().st_mtime_ns == before["teacup"]  # not run again
    assert files["sawtooth"].stat().st_mtime_ns > before["sawtooth"]  # run again
    assert (out / "models" / "sawtooth" / "done.json").is_file()
    pd.testing.assert_frame_equal(
        _table(out / "table4.csv"), t.drop(columns=["seconds", "hierarchy_cached"])
    )
    done = json.loads((out / "models" / "teacup" / "done.json").read_text())
    assert done["model"] == "procedural:teacup"
    local = tmp_path / "local"
    assert main(["exceptions", "procedural:sawtooth", *ARGS, "--out", str(local)]) == 0
    parquet = pd.read_parquet(out / "models" / "sawtooth" / "clusters.parquet")
    csv = pd.read_csv(local / "clusters.csv")
    assert list(parquet.columns) == list(csv.columns)
    for col in csv.columns:
        if csv[col].dtype.kind == "f":
            np.testing.assert_array_equal(parquet[col].to_numpy(), csv[col].to_numpy())
        else:
            assert (parquet[col].to_numpy() == csv[col].to_numpy()).all()


def test_clusters_none_writes_no_table(tmp_path):
    out = tmp_path / "n"
    (out).mkdir()
    (out / "clusters.csv").write_text("stale")
    assert main(["exceptions", "procedural:teacup", *ARGS, "--out", str(out),
                 "--estimator", "none", "--clusters", "none"]) == 0  # fmt: skip
    assert (out / "table4.csv").is_file() and not (out / "clusters.csv").exists()


def _worker_settings() -> tuple:
    import dask

    get = dask.config.get
    return (
        os.environ.get("OMP_NUM_THREADS", "unset"), os.environ.get("OMP_WAIT_POLICY", "unset"),
        get("distributed.worker.profile.enabled"), get("distributed.admin.tick.interval"),
    )  # fmt: skip


@pytest.mark.parametrize("policy", [None, "ACTIVE"])
def test_local_cluster_keeps_the_driver_environment(monkeypatch, policy):
    """Dask's nannies run in the driver and would write OMP_NUM_THREADS=1 (and more) into
    its environment before spawning; the workers get the driver's environment and the
    driver keeps its own. The workers' OpenMP threads wait passively unless the driver
    says otherwise, and their profiler and watchdog are off / slow (LOCAL_CLUSTER_CONFIG)."""
    from harness.sweep import dask_client

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    if policy is None:
        monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    else:
        monkeypatch.setenv("OMP_WAIT_POLICY", policy)
    before = dict(os.environ)
    with dask_client(1) as client:
        assert dict(os.environ) == before
        seen = client.run(_worker_settings)
    assert list(seen.values()) == [("unset", policy or "PASSIVE", False, "1s")]
    assert dict(os.environ) == before


def test_statistics_threads_follow_the_task():
    """``accumulate(stats_threads=1)``, as a task sharing the cores runs it: the statistics
    thread's numba loops run on one thread, and the statistics are the same bits."""
    import numba

    from harness.directions import sphere_directions
    from harness.pipeline import Inputs, accumulate
    from harness.stats import ExceptionStats

    config = Config(experiment="exceptions", name="t")
    mesh, tree, packed, A, n_faces = _prepare("procedural:teacup", config, None)
    dirs = sphere_directions(64, "fibonacci")
    out = []
    for threads in (None, 1):
        stats = ExceptionStats(A, n_faces, len(dirs), config.stats, packed.order)
        seen, tiles = [], []

        def on_tile(t, stats=stats, seen=seen, tiles=tiles):
            seen.append(numba.get_num_threads())
            tiles.append(stats.take_tile_sums())

        inputs = Inputs(mesh, tree, None, packed, dirs)
        accumulate(inputs, config, stats, on_tile=on_tile, stats_threads=threads)
        out.append((seen, stats.state(), tiles))
    (seen_default, a, ta), (seen_one, b, tb) = out
    assert set(seen_one) == {1} and len(seen_one) == 2
    assert set(seen_default) == {numba.config.NUMBA_NUM_THREADS}
    for key in ("n_exc", "dx_max", "dx_argmax", "nviol", "worst"):
        assert np.array_equal(np.asarray(a[key]), np.asarray(b[key]))
    assert all(np.array_equal(x, y) for x, y in zip(ta, tb, strict=True))
