"""Streamed Table 4 statistics on hand-made blocks with known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from harness.config import StatsConfig
from harness.stats import ExceptionStats

# 4 clusters (two leaves, one internal of 2 faces, one of 20 faces, one of zero area), 5 directions
A = np.array([1.0, 2.0, 4.0, 10.0, 0.0])
NF = np.array([1, 1, 2, 20, 3])
SUPA = np.array(
    [
        [0.5, 0.0, 0.2, 0.0, 0.1],
        [1.0, 1.0, 0.0, 0.0, 0.0],
        [1.0, 2.0, 0.5, 0.0, 0.3],
        [3.0, 0.0, 5.0, 1.0, 2.0],
        [0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)
VPA = np.array(
    [
        [0.5, 0.0, 0.2, 0.0, 0.1],  # leaf: exact
        [1.0, 1.0, 0.0, 0.0, 0.0],
        [1.0, 1.996, 0.5, 0.04, 0.3],  # dx: 0, 0.001, 0, -0.01, 0
        [2.95, 0.1, 4.8, 1.0, 1.99],  # dx: 0.005, -0.01, 0.02, 0, 0.001
        [0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)
NUPA = SUPA + np.array(
    [[0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 1, 0, 0, 0], [1, 1, 1, 1, 1], [0] * 5]
)
UPPER = NUPA.copy()
UPPER[3, 2] -= 0.5  # one violation of upper >= nupa, excess 0.05


def run(block: int) -> ExceptionStats:
    st = ExceptionStats(A, NF, 5, StatsConfig())
    for i in range(0, 5, block):
        s = slice(i, min(i + block, 5))
        st.add(
            i, {"supa": SUPA[:, s], "vpa": VPA[:, s], "nupa": NUPA[:, s], "upper_obb": UPPER[:, s]}
        )
    return st


def test_known_answers():
    st = run(5)
    assert st.complete
    s = st.summary()
    # dx > 0 + eps: cluster 2 dir 1 (0.001), cluster 3 dirs 0, 2, 4 -> 4 pairs of 25
    assert (s["n_gt_0"], s["n_gt_0.001"], s["n_gt_0.01"]) == (4, 2, 1)
    np.testing.assert_allclose(s["pct_gt_0"], 100 * 4 / 25)
    np.testing.assert_allclose(s["pct_internal_gt_0"], 100 * 4 / 15)  # 3 internal clusters
    np.testing.assert_allclose(s["pct_internal_gt_0.01"], 100 * 1 / 15)
    cl = st.clusters()
    np.testing.assert_allclose(cl["dx_max"], [0, 0, 0.001, 0.02, 0], atol=1e-15)
    np.testing.assert_array_equal(cl["dx_argmax"], [0, 0, 1, 2, 0])
    np.testing.assert_allclose(s["avg_max_all"], (0.001 + 0.02) / 5, rtol=1e-12)
    np.testing.assert_allclose(s["avg_max_exc"], (0.001 + 0.02) / 2, rtol=1e-12)
    assert s["clusters_with_exception"] == 2
    np.testing.assert_allclose(s["max_ge16"], 0.02, rtol=1e-12)
    # RMS of (vpa - supa)/A for cluster 3: dx values 0.005, -0.01, 0.02, 0, 0.001
    rms = np.sqrt(np.mean(np.array([0.005, 0.01, 0.02, 0, 0.001]) ** 2))
    np.testing.assert_allclose(cl["rms_vpa_supa"][3], rms, rtol=1e-12)
    np.testing.assert_allclose(cl["rms_nupa_supa"], [0, 0, np.sqrt(0.25**2 / 5), 0.1, 0])
    np.testing.assert_array_equal(cl["viol_upper_obb_nupa"], [0, 0, 0, 1, 0])
    np.testing.assert_allclose(cl["worst_upper_obb_nupa"][3], 0.05, rtol=1e-12)
    b = st.bounds().set_index(["upper", "lower"])
    assert b.loc[("upper_obb", "nupa"), "violations"] == 1
    assert b.loc[("vpa", "supa"), "violations"] == s["n_gt_0"]  # same test, same eps
    assert b.loc[("nupa", "vpa"), "violations"] == 1  # cluster 2, direction 3: vpa 0.04 > 0


@pytest.mark.parametrize("block", [1, 2, 3])
def test_streaming_identical(block):
    whole, parts = run(5), run(block)
    assert whole.summary() == parts.summary()
    pd.testing.assert_frame_equal(whole.clusters(), parts.clusters(), check_exact=True)
    pd.testing.assert_frame_equal(whole.bounds(), parts.bounds(), check_exact=True)


def test_streaming_identical_random_blocks_of_1_7_all():
    rng = np.random.default_rng(5)
    C, D = 50, 71  # sums over three tiles (SUM_TILE = 32), the last one partial
    a = rng.uniform(0.5, 2, C)
    nf = rng.integers(1, 40, C)
    s, v = rng.uniform(0, 1, (C, D)), rng.uniform(0, 1, (C, D))
    out = []
    for block in (1, 7, 40, D):
        st = ExceptionStats(a, nf, D, StatsConfig(thresholds=(0.0, 0.1, 0.3)))
        for i in range(0, D, block):
            st.add(i, {"supa": s[:, i : i + block], "vpa": v[:, i : i + block]})
        out.append((st.summary(), st.clusters()))
    for summ, frame in out[1:]:
        assert summ == out[0][0]
        pd.testing.assert_frame_equal(frame, out[0][1], check_exact=True)
    dx = (s - v) / a[:, None]
    np.testing.assert_array_equal(out[0][1]["dx_max"], dx.max(axis=1))
    np.testing.assert_array_equal(out[0][1]["dx_argmax"], dx.argmax(axis=1))
    assert out[0][0]["n_gt_0.1"] == int((dx > 0.1 + 1e-12).sum())


def test_rounding_below_eps_is_not_an_exception():
    st = ExceptionStats(np.array([1.0]), np.array([5]), 2)
    st.add(0, {"supa": np.array([[0.3 + 1e-17, 0.0]]), "vpa": np.array([[0.3, 1e-18]])})
    assert st.summary()["n_gt_0"] == 0


def test_bad_blocks_rejected():
    st = ExceptionStats(A, NF, 5)
    st.add(0, {"supa": SUPA[:, :2], "vpa": VPA[:, :2]})
    with pytest.raises(ValueError, match="added twice"):
        st.add(1, {"supa": SUPA[:, 1:3], "vpa": VPA[:, 1:3]})
    with pytest.raises(ValueError, match="share one"):
        st.add(2, {"supa": SUPA[:, 2:4], "vpa": VPA[:, 2:3]})


# --- the pipeline and the CLI ------------------------------------------------------------


def _config(estimator: str, block: int, count: int = 16):
    from harness.config import Config, DirectionsConfig, StatsConfig, VpaConfig

    return Config(
        experiment="exceptions",
        name="t",
        directions=DirectionsConfig(count=count, method="fibonacci"),
        vpa=VpaConfig(estimator=estimator),
        stats=StatsConfig(block=block),
    )


def test_pipeline_without_rays_and_block_invariance():
    from cluster_trees import median_split_tree

    from harness.pipeline import run_exceptions
    from harness.procedural import teacup

    mesh = teacup()
    tree = median_split_tree(mesh)
    runs = [
        run_exceptions(mesh, _config("none", b), progress=False, tree=tree, keep_areas=True)
        for b in (1, 5, 16)
    ]
    (s0, c0, a0), *rest = runs
    assert s0["rays"] == 0 and "pct_gt_0" not in s0 and "dx_max" not in c0
    assert s0["viol_pct_nupa_supa"] == 0 and s0["viol_pct_upper_obb_nupa"] == 0
    assert s0["viol_pct_upper_aabb_nupa"] == 0
    np.testing.assert_array_equal(c0["depth"], tree.depth)
    for s, c, a in rest:
        assert {k: v for k, v in s.items() if k != "seconds"} == {
            k: v for k, v in s0.items() if k != "seconds"
        }
        pd.testing.assert_frame_equal(c, c0, check_exact=True)
        np.testing.assert_array_equal(a["nupa"], a0["nupa"])
    assert set(a0) >= {"supa", "nupa", "upper_obb", "directions", "order", "start", "end"}


def test_pipeline_centroid_vpa_consistent():
    from cluster_trees import median_split_tree

    from harness.pipeline import run_exceptions
    from harness.procedural import teacup

    mesh = teacup(12)
    s, c, a = run_exceptions(
        mesh, _config("centroid", 8), progress=False, tree=median_split_tree(mesh),
        keep_areas=True,
    )  # fmt: skip
    assert s["rays"] > 0
    assert s["viol_pct_nupa_vpa"] == 0  # VPA <= NUPA always
    A = c["area"].to_numpy()[:, None]
    dx = (a["supa"] - a["vpa_centroid"]) / A
    assert s["n_gt_0"] == int((dx > 1e-12).sum())
    np.testing.assert_allclose(c["dx_max"], dx.max(axis=1))
    np.testing.assert_allclose(s["pct_internal_gt_0"], 100 * (dx[mesh.n_faces :] > 1e-12).mean())
    np.testing.assert_array_equal(c["vpa_sum"], np.cumsum(a["vpa_centroid"], axis=1)[:, -1])
    np.testing.assert_array_equal(c["supa_sum"], np.cumsum(a["supa"], axis=1)[:, -1])


def test_cli_bad_input(tmp_path):
    from harness.commands.exceptions import parse_thresholds
    from harness.errors import HarnessError
    from harness.pipeline import check_config, run_exceptions
    from harness.procedural import grid

    assert parse_thresholds("0, 0.001,0.01") == (0.0, 0.001, 0.01)
    with pytest.raises(HarnessError, match="--thresholds: expected comma-separated"):
        parse_thresholds("0,x")
    with pytest.raises(HarnessError, match=r"\[vpa\] estimator: unknown 'foo'"):
        check_config(_config("foo", 4))
    with pytest.raises(HarnessError, match="stratified needs a square count"):
        check_config(dataclasses_replace_dirs(_config("none", 4)))
    with pytest.raises(HarnessError, match="limited to 5000 faces"):
        run_exceptions(grid(51, 51), _config("none", 4), progress=False, keep_areas=True)


def dataclasses_replace_dirs(cfg):
    import dataclasses

    from harness.config import DirectionsConfig

    return dataclasses.replace(cfg, directions=DirectionsConfig(count=500, method="stratified"))


# --- the fused path ----------------------------------------------------------------------


def _fused_vs_public(mesh, tree, dirs, block, with_vpa):
    from harness.attributes import compute_attributes
    from harness.estimators import ESTIMATORS, pack

    at = compute_attributes(mesh, tree)
    rng = np.random.default_rng(7)
    D = len(dirs)
    vpa = None
    if with_vpa:  # between 0 and NUPA, some exactly SUPA, some above it: exceptions at all t
        nu, su = ESTIMATORS["nupa"](at, dirs), ESTIMATORS["supa"](at, dirs)
        vpa = np.where(rng.random(nu.shape) < 0.3, su, nu * rng.random(nu.shape))
    public = ExceptionStats(at.A, at.n_faces, D, StatsConfig())
    fused = ExceptionStats(at.A, at.n_faces, D, StatsConfig())
    packed = pack(at)
    for i in range(0, D, block):
        sl = slice(i, min(i + block, D))
        blocks = {name: f(at, dirs[sl]) for name, f in ESTIMATORS.items()}
        if vpa is not None:
            blocks["vpa"] = vpa[:, sl]
        public.add(i, blocks)
        fused.add_estimators(i, packed, dirs[sl], None if vpa is None else vpa[:, sl])
    return public, fused


@pytest.mark.parametrize("with_vpa", [False, True])
def test_fused_statistics_bit_identical_to_public_estimators(with_vpa):
    """Same operations in the same order: every statistic equal bit for bit, any block size."""
    from cluster_trees import chain_tree, median_split_tree

    from harness.directions import sphere_directions
    from harness.mesh import from_arrays
    from harness.procedural import teacup

    dirs = np.concatenate(
        [sphere_directions(100), np.eye(3), -np.eye(3), [[0.6, 0.8, 0.0], [0.0, -0.6, 0.8]]]
    )
    cup = teacup()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [5, 5, 5]], float)
    f = np.array([[0, 1, 2], [0, 3, 4], [5, 5, 5], [1, 3, 2], [0, 2, 1]])  # zero-area faces
    degenerate = from_arrays(v, f, normalise=False)
    cases = [(cup, median_split_tree(cup)), (degenerate, chain_tree(len(f), 3))]
    for mesh, tree in cases:
        ref = None
        for block in (1, 13, len(dirs)):
            public, fused = _fused_vs_public(mesh, tree, dirs, block, with_vpa)
            assert fused.complete
            assert fused.summary() == public.summary()
            pd.testing.assert_frame_equal(fused.clusters(), public.clusters(), check_exact=True)
            pd.testing.assert_frame_equal(fused.bounds(), public.bounds(), check_exact=True)
            if ref is None:
                ref = fused.clusters()
            pd.testing.assert_frame_equal(fused.clusters(), ref, check_exact=True)
            _check_sums(mesh, tree, dirs, fused.clusters(), with_vpa)
    if with_vpa:  # the synthetic VPA does exercise the exception counts and bound violations
        s = public.summary()
        assert s["n_gt_0.01"] > 0
        assert public.bounds().set_index(["upper", "lower"]).loc[("vpa", "supa"), "violations"] > 0


def test_statistics_in_another_row_order_are_bit_identical():
    """Accumulators held in the VPA engine's pre-order (or any order): the array path, the
    fused path reading an engine's rows in place (every cluster's, or the internal nodes'
    with the leaves by formula), their merge and tile sums give the outputs of id-ordered
    statistics bit for bit."""
    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.estimators import ESTIMATORS, pack
    from harness.hierarchy import build_hierarchy
    from harness.procedural import teacup
    from harness.vpa import VpaRows, check_dirs, pre_order_nodes
    from harness.vpa.leaves import leaf_vpa

    mesh = teacup()
    tree = build_hierarchy(mesh)
    at = compute_attributes(mesh, tree)
    dirs = sphere_directions(49)
    D, C, F = len(dirs), tree.n_nodes, tree.n_faces
    nu, su = ESTIMATORS["nupa"](at, dirs), ESTIMATORS["supa"](at, dirs)
    rng = np.random.default_rng(3)
    vpa = np.where(rng.random(nu.shape) < 0.3, su, nu * rng.random(nu.shape))
    vdirs = check_dirs(dirs)  # the leaves as the engine has them (stratified, 3 samples)
    an = mesh.area_normals
    vpa[:F] = [[leaf_vpa(an, c, w, 3)[0] for w in vdirs] for c in range(F)]
    assert (vpa[:F] > 0).any() and (vpa[:F] != su[:F]).any()
    ref = ExceptionStats(at.A, at.n_faces, D)
    ref.add_estimators(0, pack(at), dirs, vpa)
    for order in (pre_order_nodes(tree), rng.permutation(C)):
        assert sorted(order) == list(range(C))
        packed = pack(at, order)
        inner = order[order >= F]
        runs = {k: ExceptionStats(at.A, at.n_faces, D, order=order) for k in ("all", "in", "ar")}
        parts = [ExceptionStats(at.A, at.n_faces, D, order=order) for _ in range(2)]
        for j0, j1 in ((0, 7), (7, 32), (32, D)):  # blocks inside and across a sum tile
            rows = VpaRows(np.ascontiguousarray(vpa[order, j0:j1].T))
            runs["all"].add_estimators(j0, packed, dirs[j0:j1], rows)
            rows = VpaRows(np.ascontiguousarray(vpa[inner, j0:j1].T), vdirs[j0:j1], 3)
            runs["in"].add_estimators(j0, packed, dirs[j0:j1], rows)
            blocks = {name: f(at, dirs[j0:j1]) for name, f in ESTIMATORS.items()}
            runs["ar"].add(j0, blocks | {"vpa": vpa[:, j0:j1]})
            parts[j0 >= 32].add_estimators(j0, packed, dirs[j0:j1], vpa[:, j0:j1])
        merged = ExceptionStats(at.A, at.n_faces, D, order=order)
        for part in parts:
            merged.merge(part.state())
            merged.add_tile_sums(part.take_tile_sums())
        for st in (*runs.values(), merged):
            assert st.summary() == ref.summary()
            pd.testing.assert_frame_equal(st.clusters(), ref.clusters(), check_exact=True)
            pd.testing.assert_frame_equal(st.bounds(), ref.bounds(), check_exact=True)
        with pytest.raises(ValueError, match="cluster order"):
            runs["all"].add_estimators(0, pack(at), dirs[:1])


def _check_sums(mesh, tree, dirs, clusters, with_vpa):
    """supa_sum / vpa_sum are the tiled direction-order sums of the public per-direction values."""
    from harness.attributes import compute_attributes
    from harness.estimators import supa
    from harness.stats import SUM_TILE

    su = supa(compute_attributes(mesh, tree), dirs)
    # per tile a sequential sum (cumsum) in direction order, the tiles added in order: the
    # same operations, bit for bit
    total = np.zeros(len(su))
    for t in range(0, su.shape[1], SUM_TILE):
        total = total + np.cumsum(su[:, t : t + SUM_TILE], axis=1)[:, -1]
    np.testing.assert_array_equal(clusters["supa_sum"], total)
    np.testing.assert_allclose(clusters["supa_sum"], su.sum(axis=1), rtol=1e-12, atol=1e-15)
    assert ("vpa_sum" in clusters.columns) == with_vpa


def test_known_sums():
    cl = run(2).clusters()
    np.testing.assert_allclose(cl["supa_sum"], SUPA.sum(axis=1), rtol=1e-15)
    np.testing.assert_allclose(cl["vpa_sum"], VPA.sum(axis=1), rtol=1e-15)
    st = ExceptionStats(A, NF, 5)
    st.add(0, {"nupa": NUPA, "upper_obb": UPPER})
    assert "supa_sum" not in st.clusters().columns and "vpa_sum" not in st.clusters().columns


def test_fused_bad_input():
    from cluster_trees import median_split_tree

    from harness.attributes import compute_attributes
    from harness.estimators import pack
    from harness.procedural import grid

    mesh = grid(3, 3)
    at = compute_attributes(mesh, median_split_tree(mesh))
    st = ExceptionStats(at.A, at.n_faces, 4)
    d = np.eye(3)[:2]
    with pytest.raises(ValueError, match="vpa has shape"):
        st.add_estimators(0, pack(at), d, np.zeros((3, 2)))
    st.add_estimators(0, pack(at), d)
    with pytest.raises(ValueError, match="added twice"):
        st.add_estimators(1, pack(at), d)
    with pytest.raises(ValueError, match=r"dirs must be a \(d, 3\) array"):
        st.add_estimators(2, pack(at), np.zeros((2, 2)))


def test_pipeline_fused_equals_kept_areas_path():
    """run_exceptions without areas (fused kernel) == with areas (public estimators)."""
    from cluster_trees import median_split_tree

    from harness.pipeline import run_exceptions
    from harness.procedural import teacup

    mesh = teacup(12)
    tree = median_split_tree(mesh)
    for est in ("none", "centroid"):
        cfg = _config(est, 6, count=20)
        s1, c1, a1 = run_exceptions(mesh, cfg, progress=False, tree=tree)
        s2, c2, _ = run_exceptions(mesh, cfg, progress=False, tree=tree, keep_areas=True)
        assert a1 is None
        s1.pop("seconds"), s2.pop("seconds")
        assert s1 == s2
        pd.testing.assert_frame_equal(c1, c2, check_exact=True)
        assert ("vpa_sum" in c1.columns) == (est != "none") and "supa_sum" in c1.columns


def test_merged_tiles_identical_to_one_pass():
    """Two workers' states merged and their tile sums added in tile order give one pass's
    statistics bit for bit, including an argmax tie across the workers (smaller index wins)."""
    from harness.stats import SUM_TILE

    rng = np.random.default_rng(11)
    C, D = 40, 100
    a = rng.uniform(0.5, 2, C)
    nf = rng.integers(1, 40, C)
    s, v = rng.uniform(0, 1, (C, D)), rng.uniform(0, 1, (C, D))
    up = s + rng.uniform(-0.05, 1, (C, D))
    s[:, 80], v[:, 80] = s[:, 10], v[:, 10]  # the same Δx in both workers' ranges
    cfg = StatsConfig(thresholds=(0.0, 0.2))

    def blocks(st, j0, j1, block):
        for i in range(j0, j1, block):
            sl = slice(i, min(i + block, j1))
            st.add(i, {"supa": s[:, sl], "vpa": v[:, sl], "nupa": up[:, sl]})
            yield sl.stop

    whole = ExceptionStats(a, nf, D, cfg)
    for _ in blocks(whole, 0, D, 7):
        pass
    driver = ExceptionStats(a, nf, D, cfg)
    tiles = {}
    for j0, j1 in ((2 * SUM_TILE, D), (0, 2 * SUM_TILE)):  # the later range finishes first
        part = ExceptionStats(a, nf, D, cfg)
        for stop in blocks(part, j0, j1, 16):
            if stop % SUM_TILE == 0 or stop == j1:
                tiles[(stop - 1) // SUM_TILE] = part.take_tile_sums()
        driver.merge(part.state())
    for t in sorted(tiles):
        driver.add_tile_sums(tiles[t])
    assert driver.complete and driver.summary() == whole.summary()
    pd.testing.assert_frame_equal(driver.clusters(), whole.clusters(), check_exact=True)
    pd.testing.assert_frame_equal(driver.bounds(), whole.bounds(), check_exact=True)
    dx = (s - v) / a[:, None]
    assert (whole.dx_argmax == dx.argmax(axis=1)).all() and (dx.argmax(axis=1) == 10).any()
    with pytest.raises(ValueError, match="overlap"):
        driver.merge(part.state())


def test_fused_nupa_in_small_units_is_bit_identical():
    """The fused kernel's NUPA summed in units of a few nodes with many top nodes above them
    (and in one unit, the default on a small model), with the rows in pre-order, in another
    order or by id: the statistics of the public estimators' arrays, bit for bit."""
    from dataclasses import replace

    from harness.attributes import compute_attributes
    from harness.directions import sphere_directions
    from harness.estimators import ESTIMATORS, nupa_plan, pack
    from harness.hierarchy import build_hierarchy
    from harness.procedural import teacup
    from harness.vpa import VpaRows, check_dirs, pre_order_nodes
    from harness.vpa.leaves import leaf_vpa

    mesh = teacup()
    tree = build_hierarchy(mesh)
    at = compute_attributes(mesh, tree)
    dirs = sphere_directions(36)
    D, C, F = len(dirs), tree.n_nodes, tree.n_faces
    rng = np.random.default_rng(5)
    nu, su = ESTIMATORS["nupa"](at, dirs), ESTIMATORS["supa"](at, dirs)
    vpa = np.where(rng.random(nu.shape) < 0.3, su, nu * rng.random(nu.shape))
    vdirs = check_dirs(dirs)  # the leaves as the engine has them
    vpa[:F] = [[leaf_vpa(mesh.area_normals, c, w, 1)[0] for w in vdirs] for c in range(F)]
    ref = ExceptionStats(at.A, at.n_faces, D)
    ref.add(0, {name: f(at, dirs) for name, f in ESTIMATORS.items()} | {"vpa": vpa})
    assert ref.summary()["n_gt_0.01"] > 0
    for order in (pre_order_nodes(tree), rng.permutation(C), None):
        ids = np.arange(C) if order is None else order
        for unit in (1, 7, 64, C):
            plan = nupa_plan(at, order, unit)
            assert len(plan.top) == np.count_nonzero(2 * at.n_faces - 1 > unit)
            assert len(plan.units) == len(plan.top) + 1 and plan.height <= min(unit, C)
            packed = replace(pack(at, order), plan=plan)
            st = ExceptionStats(at.A, at.n_faces, D, order=order)
            for j0, j1 in ((0, 7), (7, D)):
                inner = ids[ids >= F]
                rows = VpaRows(np.ascontiguousarray(vpa[inner, j0:j1].T), vdirs[j0:j1])
                st.add_estimators(j0, packed, dirs[j0:j1], rows)
            assert st.summary() == ref.summary()
            pd.testing.assert_frame_equal(st.clusters(), ref.clusters(), check_exact=True)
            pd.testing.assert_frame_equal(st.bounds(), ref.bounds(), check_exact=True)


def test_frames_in_a_permuted_row_order_with_a_tile_running_match_the_id_order():
    """The outputs gathered by cluster id (whole rows, in parallel: harness.stats_frame) from
    rows in another order, with blocks inside a tile (its partial sums added), are the
    id-ordered instance's bit for bit, and ``frames()`` is the three outputs."""
    rng = np.random.default_rng(5)
    for block in (2, 5):
        ref = run(block)
        for order in (rng.permutation(len(A)), np.arange(len(A))[::-1].copy()):
            st = ExceptionStats(A, NF, 5, StatsConfig(), order=order)
            for i in range(0, 5, block):
                s = slice(i, min(i + block, 5))
                blocks = {"supa": SUPA, "vpa": VPA, "nupa": NUPA, "upper_obb": UPPER}
                st.add(i, {k: v[:, s] for k, v in blocks.items()})
            assert (len(st._part) == len(A)) == (block == 2)  # blocks inside the tile
            summary, bounds, clusters = st.frames()
            assert summary == ref.summary() == st.summary()
            for got, want in ((clusters, ref.clusters()), (bounds, ref.bounds())):
                pd.testing.assert_frame_equal(got, want, check_exact=True)
            pd.testing.assert_frame_equal(st.clusters(), clusters, check_exact=True)
            assert clusters["viol_upper_obb_nupa"].dtype == np.int32
