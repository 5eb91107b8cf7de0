"""Streamed Table 4 statistics and bound checks over blocks of directions.

Feed :meth:`ExceptionStats.add` one block of directions at a time: a dict of
``(C, d)`` arrays named ``supa``, ``vpa``, ``nupa`` and any of the upper
bounds (:data:`harness.estimators.ESTIMATORS`), with the block's first
direction index. Memory is O(C) per statistic, never O(C·D); every per-cluster
accumulation runs over the directions in index order, so the results are
bit-identical however the directions are split into blocks.

Sums over directions run in tiles of :data:`SUM_TILE` directions fixed by the
direction index (0..31, 32..63, ...): each tile is summed from 0 in direction
order and the tile sums are added to the total in tile order. The tiles do not
depend on the blocks, so any block size gives the same bits, and the statistics
merge: counts add, maxima take the larger (ties: the smaller direction index),
and the tile sums of separate workers add in tile order
(:meth:`ExceptionStats.state`, :meth:`~ExceptionStats.take_tile_sums`,
:meth:`~ExceptionStats.merge`, :meth:`~ExceptionStats.add_tile_sums`), so a
distributed run gives a local run's results bit for bit.

Definitions (docs/math.md §2, §13):

* ``Δx = (SUPA − VPA) / A``; a cluster of zero area has ``Δx = 0`` (it has no
  projected area to get wrong).
* A pair (cluster, direction) is an exception at threshold ``t`` when
  ``Δx > t + eps``. Percentages are reported over *all* nodes (C·D pairs) and
  over *internal* nodes only ((C − F)·D pairs; a leaf is one face, which can
  never be an exception).
* ``Δx_max``: per cluster, the maximum over directions (and the first
  direction attaining it). ``avg_max_all`` averages ``max(Δx_max, 0)`` over all
  clusters (a cluster without an exception contributes 0), ``avg_max_exc``
  averages ``Δx_max`` over the clusters with at least one exception at the
  smallest threshold; ``max_ge<min_faces>`` is the largest ``max(Δx_max, 0)``
  over clusters of at least ``min_faces`` faces.
* Bound checks, for each pair (upper, lower) of :data:`PAIRS` whose arrays
  are given: per cluster the number of directions with
  ``(lower − upper)/A > eps`` (a violation), the largest such excess, and the
  RMS over directions of ``(upper − lower)/A`` (the depth plots, Figs. 56/57).
  These gaps are computed as ``(upper − lower) · (1/A)`` (within an ulp of the
  quotient; the divisions dominated the fused kernel), Δx as the quotient.
* Numerical stress (``summary``): ``vpa_nan``, ``vpa_negative`` and ``vpa_above_front``
  count the (cluster, direction) pairs whose VPA is NaN, negative, or above the
  cluster's projected front area Σ_i (a_i·ω)⁺ (the NUPA) by more than eps·A (the
  violations of the pair (nupa, vpa)); each is 0 for a sound estimator.
* ``supa_sum``, ``vpa_sum``: per cluster ``Σ_k SUPA(ω_k)`` and ``Σ_k VPA(ω_k)``
  over the directions, summed in direction order (the quadratures of the
  internal form factors, :func:`harness.formfactor.internal_form_factors`).

:meth:`ExceptionStats.add_estimators` is the fused path (kernels in
:mod:`harness.stats_kernels`, each statistic written once for both paths): it evaluates every
estimator of :data:`harness.estimators.ESTIMATORS` for a block of directions
inside the accumulation kernel (parallel over chunks of clusters) instead of
taking (C, d) arrays. Every value and every accumulation is
the same floating-point operation in the same order as ``add`` fed with the
public estimators, so the statistics are bit-identical to that path, and,
since each cluster is accumulated by one thread in direction order, the same
for any block size and thread count.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from harness.config import StatsConfig
from harness.estimators import TILE_VALUES, Packed
from harness.stats_frame import ById
from harness.stats_kernels import (
    SUM_PAIRS,
    SUM_SUPA,
    SUM_TILE,
    SUM_VPA,
    accumulate_dx,
    accumulate_pair,
    accumulate_sum,
    count_bad,
    fused_block,
)
from harness.vpa import VpaRows

#: (upper, lower) pairs checked and RMS-accumulated when both arrays are given.
PAIRS: tuple[tuple[str, str], ...] = (
    ("nupa", "supa"),
    ("upper_obb", "nupa"),
    ("upper_aabb", "nupa"),
    ("upper_obb_box", "nupa"),
    ("projected_box", "nupa"),
    ("vpa", "supa"),
    ("nupa", "vpa"),
    ("upper_obb", "vpa"),
    ("upper_aabb", "vpa"),
    ("upper_obb_box", "vpa"),
    ("projected_box", "vpa"),
)


#: Sum columns: SUPA, VPA, then one squared-gap sum per entry of PAIRS.
SUM_COLUMNS = SUM_PAIRS + len(PAIRS)
_NO_PART = np.zeros((0, SUM_COLUMNS))


def _same_order(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return a is b or np.array_equal(a, b)


def threshold_label(t: float) -> str:
    """Column suffix for a threshold, its shortest round-trip repr: 0 -> '0', 0.001 -> '0.001'.

    ``float(threshold_label(t)) == t``, so distinct thresholds get distinct columns.
    """
    text = repr(float(t) + 0.0)  # + 0.0: -0.0 -> 0.0
    return text.removesuffix(".0")


class ExceptionStats:
    """Accumulates Table 4 statistics and bound checks block by block.

    Parameters
    ----------
    A : (C,) float
        Cluster areas.
    n_faces : (C,) int
        Faces per cluster (leaves have 1).
    n_directions : int
        Total directions D that will be added.
    config : StatsConfig
        Thresholds, eps, min_faces.
    order : (C,) int, optional
        The accumulators' row order: row ``x`` holds cluster ``order[x]`` (the VPA engine's
        pre-order slots, :func:`harness.vpa.pre_order_nodes`, so that the fused path reads
        the engine's rows in place); the outputs are by cluster id whatever the order.
        Instances merged with each other need the same order.
    """

    def __init__(
        self,
        A: np.ndarray,
        n_faces: np.ndarray,
        n_directions: int,
        config: StatsConfig | None = None,
        order: np.ndarray | None = None,
    ) -> None:
        self.config = config or StatsConfig()
        A = np.ascontiguousarray(A, dtype=np.float64)
        n_faces = np.asarray(n_faces, dtype=np.int64)
        C = len(A)
        self.order = None if order is None else np.asarray(order, dtype=np.int64)
        self._slot = None  # the row of each cluster id (made for the outputs)
        if self.order is not None:
            if self.order.shape != (C,):
                raise ValueError(f"order has shape {self.order.shape}, expected {(C,)}")
            A, n_faces = A[self.order], n_faces[self.order]
        self.A, self.n_faces = A, n_faces.astype(np.int32)  # (int64 in the outputs)
        self.n_directions = int(n_directions)
        self._thr = np.array(self.config.thresholds, dtype=np.float64) + self.config.eps
        # counters no larger than D (uint16 below 65,536 directions) and int32 direction
        # indices: a quarter / half the bytes per cluster of int64
        count = np.uint16 if self.n_directions < 2**16 else np.int32
        self.n_exc = np.zeros((C, len(self._thr)), count)
        self.dx_max = np.full(C, -np.inf)
        self.dx_argmax = np.full(C, -1, np.int32)
        self.has_dx = False
        self.has_sum = {"supa": False, "vpa": False}
        # sums by column: SUPA, VPA, then the squared gap of each entry of PAIRS; totals of
        # the completed tiles and the running tile's partial sums
        self._sums = np.zeros((C, SUM_COLUMNS))
        self._part = _NO_PART  # allocated once a block ends inside a tile
        # one column per entry of PAIRS (a cluster's accumulators share a cache line or two)
        self._nviol = np.zeros((C, len(PAIRS)), count)
        self._worst = np.zeros((C, len(PAIRS)))
        #: the PAIRS in use, by their column
        self.pairs: dict[tuple[str, str], int] = {}
        self.seen = np.zeros(self.n_directions, bool)
        #: VPA values seen that are NaN, and that are negative (a sound estimator has none)
        self.vpa_bad = np.zeros(2, np.int64)

    def _by_id(self) -> ById:
        """The accumulators by cluster id, each gathered on first use
        (:mod:`harness.stats_frame`): ``n_faces`` (int64), ``A``, ``dx_max``, ``dx_argmax``
        (C,); one (C,) row per column of ``n_exc`` and ``nviol`` (int32), ``worst`` and
        ``sums`` (the completed tiles plus the running tile)."""
        if self.order is not None and self._slot is None:
            self._slot = np.empty(len(self.order), np.int64)
            self._slot[self.order] = np.arange(len(self.order))
        tables = {
            "n_faces": (self.n_faces, np.int64, None), "A": (self.A, None, None),
            "dx_max": (self.dx_max, None, None), "dx_argmax": (self.dx_argmax, None, None),
            "n_exc": (self.n_exc, np.int32, None), "nviol": (self._nviol, np.int32, None),
            "worst": (self._worst, None, None), "sums": (self._sums, None, self._part),
        }  # fmt: skip
        return ById(tables, self._slot)

    def _rows(self, by_id: np.ndarray) -> np.ndarray:
        """Per-cluster values (first axis, by cluster id) in the accumulators' row order."""
        return by_id if self.order is None else by_id[self.order]

    def _tiles_for(self, first: int, d: int) -> np.ndarray:
        """The running tile sums to pass to the kernels for block ``first..first+d-1``."""
        end = first + d
        if self._part is _NO_PART and (
            first % SUM_TILE or (end % SUM_TILE and end < self.n_directions)
        ):
            self._part = np.zeros_like(self._sums)
        return self._part

    def _checks(self) -> tuple:
        return (float(self.config.eps), self._nviol, self._worst)

    def _dx(self) -> tuple:
        return (self._thr, self.n_exc, self.dx_max, self.dx_argmax)

    def _mark(self, first: int, d: int) -> None:
        if first < 0 or first + d > self.n_directions or self.seen[first : first + d].any():
            raise ValueError(f"directions {first}..{first + d - 1} out of range or added twice")
        self.seen[first : first + d] = True

    def _use_pair(self, i: int) -> None:
        if PAIRS[i] not in self.pairs:
            self.pairs = dict(sorted({**self.pairs, PAIRS[i]: i}.items(), key=lambda kv: kv[1]))

    def _tiles(self, first: int, d: int) -> tuple:
        """The sum accumulators for block ``first..first+d-1`` (:mod:`harness.stats_kernels`)."""
        return (first, self.n_directions, self._sums, self._tiles_for(first, d))

    def _pair_arrays(self, by_id: dict[str, np.ndarray]):
        """(upper, lower), squared-gap sums, violations (int32), worst excess of each pair in
        use, by cluster id (``by_id``: :meth:`_by_id`)."""
        for pair, i in self.pairs.items():
            yield pair, by_id["sums"][SUM_PAIRS + i], by_id["nviol"][i], by_id["worst"][i]

    def _count_bad(self, vpa: np.ndarray) -> None:
        self.vpa_bad += count_bad(vpa.reshape(vpa.shape[0], -1))  # (no block-sized temporaries)

    def add(self, first: int, blocks: Mapping[str, np.ndarray]) -> None:
        """Accumulate one block of directions ``first .. first + d - 1``.

        Parameters
        ----------
        first : int
            Index of the block's first direction in the full set.
        blocks : mapping of name -> (C, d) float
            ``supa`` and ``vpa`` give the Δx statistics; every pair of
            :data:`PAIRS` present gives a bound check. The same names must be
            given for every block.
        """
        arrays = {k: np.asarray(v, dtype=np.float64) for k, v in blocks.items()}
        shapes = {v.shape for v in arrays.values()}
        if len(shapes) != 1:
            raise ValueError(f"blocks must share one (C, d) shape, got {sorted(shapes)}")
        (shape,) = shapes
        if len(shape) != 2 or shape[0] != len(self.A):
            raise ValueError(f"blocks have {shape[0]} clusters, expected {len(self.A)}")
        arrays = {k: np.ascontiguousarray(self._rows(v)) for k, v in arrays.items()}
        self._mark(first, shape[1])
        tiles = self._tiles(first, shape[1])
        if "vpa" in arrays:
            self._count_bad(arrays["vpa"])
        for col, name in ((SUM_SUPA, "supa"), (SUM_VPA, "vpa")):
            if name in arrays:
                self.has_sum[name] = True
                accumulate_sum(arrays[name], tiles, col)
        if "supa" in arrays and "vpa" in arrays:
            self.has_dx = True
            accumulate_dx(arrays["supa"], arrays["vpa"], self.A, first, self._dx())
        for i, (upper, lower) in enumerate(PAIRS):
            if upper in arrays and lower in arrays:
                self._use_pair(i)
                accumulate_pair(arrays[upper], arrays[lower], self.A, i, tiles, self._checks())

    def add_estimators(
        self,
        first: int,
        packed: Packed,
        dirs: np.ndarray,
        vpa: np.ndarray | VpaRows | None = None,
    ) -> None:
        """Accumulate one block, computing the estimators on the fly (the fused path).

        Same result as ``add(first, {name: f(attrs, dirs) for name, f in
        ESTIMATORS.items()} | {"vpa": vpa})``, bit for bit, without the (C, d)
        estimator arrays.

        Parameters
        ----------
        first : int
            Index of the block's first direction in the full set.
        packed : Packed
            :func:`harness.estimators.pack` of the clusters' attributes, in this
            instance's ``order``.
        dirs : (d, 3) float
            The block's unit directions.
        vpa : (C, d) float or VpaRows, optional
            The block's VPA by cluster id, or an engine's rows in this instance's ``order``
            (:class:`harness.vpa.VpaRows`, read in place); without it only the unoccluded
            bound checks run.
        """
        dirs = np.ascontiguousarray(dirs, dtype=np.float64)
        C = len(self.A)
        if dirs.ndim != 2 or dirs.shape[1] != 3:
            raise ValueError(f"dirs must be a (d, 3) array, got shape {dirs.shape}")
        if packed.n_clusters != C:
            raise ValueError(f"packed attributes have {packed.n_clusters} clusters, expected {C}")
        if not _same_order(packed.order, self.order):
            raise ValueError("packed attributes are not in the statistics' cluster order")
        d = len(dirs)
        F = len(packed.face_area_normals)
        names = list(TILE_VALUES)
        rows, leaves = np.empty((0, 0)), (np.empty((0, 3)), 1)
        if vpa is not None:
            if isinstance(vpa, VpaRows):
                rows = np.ascontiguousarray(vpa.rows, dtype=np.float64)
                inner = vpa.dirs is not None  # internal nodes only: the leaves by formula
                want = (d, C - F) if inner else (d, C)
                if rows.shape != want:
                    raise ValueError(f"vpa rows have shape {rows.shape}, expected {want}")
                if inner:
                    leaves = (np.ascontiguousarray(vpa.dirs), vpa.samples)
            else:
                vpa = np.asarray(vpa, dtype=np.float64)
                if vpa.shape != (C, d):
                    raise ValueError(f"vpa has shape {vpa.shape}, expected {(C, d)}")
                rows = np.ascontiguousarray(self._rows(vpa).T)
            names.append("vpa")
            self._count_bad(rows)
            self.has_dx = True
            self.has_sum["vpa"] = True
        self.has_sum["supa"] = True
        self._mark(first, d)
        use = [i for i, (u, lo) in enumerate(PAIRS) if u in names and lo in names]
        for i in use:
            self._use_pair(i)
        pairs = np.array(
            [[names.index(PAIRS[i][0]), names.index(PAIRS[i][1]), i] for i in use], np.int64
        ).reshape(-1, 3)
        ids = self.order if self.order is not None else np.empty(0, np.int64)
        fused_block(
            (packed.rows, ids), packed.face_area_normals, packed.plan.arrays(), (rows, *leaves),
            np.ascontiguousarray(dirs.T), self.A, pairs, self._tiles(first, d), self._checks(),
            self._dx(),
        )  # fmt: skip

    def state(self) -> dict:
        """The mergeable statistics (all but the sums, :meth:`take_tile_sums`) for :meth:`merge`."""
        return {
            "seen": self.seen, "n_exc": self.n_exc, "dx_max": self.dx_max,
            "dx_argmax": self.dx_argmax, "nviol": self._nviol, "worst": self._worst,
            "has_dx": self.has_dx, "has_sum": dict(self.has_sum), "pairs": dict(self.pairs),
            "vpa_bad": self.vpa_bad,
        }  # fmt: skip

    def take_tile_sums(self) -> np.ndarray:
        """(C, SUM_COLUMNS) sums of the directions added since the last call, which must end
        at a tile boundary or at the last direction; the sums restart from 0.

        Called at each tile's end, it returns that tile's own sum (0 + s is s)."""
        out = self._sums.copy() if self._part is _NO_PART else self._sums + self._part
        self._sums[:] = 0.0
        self._part = _NO_PART
        return out

    def add_tile_sums(self, sums: np.ndarray) -> None:
        """Add one tile's :meth:`take_tile_sums` to the totals; call in tile order, after
        every earlier tile (the last, possibly partial, tile last)."""
        if self._part is not _NO_PART and self._part.any():
            raise ValueError("add_tile_sums: a tile is still being accumulated here")
        self._sums += sums

    def merge(self, state: dict) -> None:
        """Merge another instance's :meth:`state` (disjoint directions): counts add, maxima
        take the larger, an argmax tie the smaller direction index (as one pass in direction
        order would)."""
        if (self.seen & state["seen"]).any():
            raise ValueError("merge: the two sets of directions overlap")
        self.seen |= state["seen"]
        self.n_exc += state["n_exc"]
        self._nviol += state["nviol"]
        self.vpa_bad += state["vpa_bad"]
        np.maximum(self._worst, state["worst"], out=self._worst)
        m, a = state["dx_max"], state["dx_argmax"]
        take = (m > self.dx_max) | ((m == self.dx_max) & (a >= 0) & (a < self.dx_argmax))
        self.dx_max[take] = m[take]
        self.dx_argmax[take] = a[take]
        self.has_dx |= state["has_dx"]
        for name, used in state["has_sum"].items():
            self.has_sum[name] |= used
        for i in state["pairs"].values():
            self._use_pair(i)

    @property
    def complete(self) -> bool:
        """True once every direction has been added."""
        return bool(self.seen.all())

    def frames(self) -> tuple[dict[str, float | int], pd.DataFrame, pd.DataFrame]:
        """:meth:`summary`, :meth:`bounds` and :meth:`clusters` from one gather of the
        accumulators by cluster id."""
        by_id = self._by_id()
        return self._summary(by_id), self._bounds(by_id), self._clusters(by_id)

    def clusters(self) -> pd.DataFrame:
        """One row per cluster: faces, area, Δx_max and argmax, exception counts, sums, checks, RMS.

        ``supa_sum`` / ``vpa_sum`` appear once SUPA / VPA values were added; the counts are
        int32.
        """
        return self._clusters(self._by_id())

    def summary(self) -> dict[str, float | int]:
        """Model-level Table 4 numbers (see module docstring for the definitions)."""
        return self._summary(self._by_id())

    def bounds(self) -> pd.DataFrame:
        """One row per checked (upper, lower) pair: violations and RMS gap over all clusters."""
        return self._bounds(self._by_id())

    def _clusters(self, by_id: dict[str, np.ndarray]) -> pd.DataFrame:
        cols: dict[str, np.ndarray] = {
            "cluster": np.arange(len(self.A)),
            "faces": by_id["n_faces"],
            "area": by_id["A"],
        }
        if self.has_dx:
            cols["dx_max"], cols["dx_argmax"] = by_id["dx_max"], by_id["dx_argmax"]
            for j, t in enumerate(self.config.thresholds):
                cols[f"n_exc_gt_{threshold_label(t)}"] = by_id["n_exc"][j]
        for col, name in ((SUM_SUPA, "supa"), (SUM_VPA, "vpa")):
            if self.has_sum[name]:  # copies, not views: the rest of the sums can go
                cols[f"{name}_sum"] = by_id["sums"][col].copy()
        n = max(int(self.seen.sum()), 1)
        for (upper, lower), sumsq, nviol, worst in self._pair_arrays(by_id):
            cols[f"rms_{upper}_{lower}"] = np.sqrt(sumsq / n)
            cols[f"viol_{upper}_{lower}"] = nviol
            cols[f"worst_{upper}_{lower}"] = worst
        # the columns as they are (no second copy of the table: a million-face model's is
        # ~0.6 KB per face)
        return pd.DataFrame(cols, copy=False)

    def _summary(self, by_id: dict[str, np.ndarray]) -> dict[str, float | int]:
        C = len(self.A)
        n_faces = by_id["n_faces"]
        internal = n_faces > 1
        n_int = int(internal.sum())
        D = int(self.seen.sum())
        out: dict[str, float | int] = {"clusters": C, "internal": n_int, "directions": D}
        if not self.has_dx:
            return out
        n_exc, dx_max = by_id["n_exc"], by_id["dx_max"]
        for j, t in enumerate(self.config.thresholds):
            lab = threshold_label(t)
            total = int(n_exc[j].sum())
            inner = int(n_exc[j, internal].sum())
            out[f"n_gt_{lab}"] = total
            out[f"pct_gt_{lab}"] = 100.0 * total / (C * D) if C * D else 0.0
            out[f"pct_internal_gt_{lab}"] = 100.0 * inner / (n_int * D) if n_int * D else 0.0
        pos = np.maximum(dx_max, 0.0)
        jmin = int(np.argmin(self.config.thresholds)) if len(self.config.thresholds) else None
        exc = n_exc[jmin] > 0 if jmin is not None else np.zeros(C, bool)
        big = n_faces >= self.config.min_faces
        out["avg_max_all"] = float(pos.mean()) if C else 0.0
        out["avg_max_exc"] = float(dx_max[exc].mean()) if exc.any() else 0.0
        out["clusters_with_exception"] = int(exc.sum())
        out[f"max_ge{self.config.min_faces}"] = float(pos[big].max()) if big.any() else 0.0
        # numerical stress: VPA values no sound estimator gives (NaN, < 0, > Σ(a_i·ω)⁺)
        above = self.pairs.get(("nupa", "vpa"))
        out["vpa_nan"], out["vpa_negative"] = (int(n) for n in self.vpa_bad)
        if above is not None:
            out["vpa_above_front"] = int(self._nviol[:, above].sum())
        return out

    def _bounds(self, by_id: dict[str, np.ndarray]) -> pd.DataFrame:
        rows = []
        D = int(self.seen.sum())
        C = len(self.A)
        internal = by_id["n_faces"] > 1
        for (upper, lower), sumsq, nviol, worst in self._pair_arrays(by_id):
            n = int(nviol.sum())
            rms = np.sqrt(sumsq / max(D, 1))
            rows.append(
                {
                    "upper": upper,
                    "lower": lower,
                    "pairs": C * D,
                    "violations": n,
                    "pct_violated": 100.0 * n / (C * D) if C * D else 0.0,
                    "clusters_violated": int((nviol > 0).sum()),
                    "max_excess": float(worst.max()) if C else 0.0,
                    "mean_rms": float(rms.mean()) if C else 0.0,
                    "mean_rms_internal": float(rms[internal].mean()) if internal.any() else 0.0,
                }
            )
        return pd.DataFrame(rows)
