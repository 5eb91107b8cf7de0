"""Internal form factors of clusters and their bounds (docs/math.md §10, Eqs. 66–72).

Enclose a cluster in a huge sphere. Its visible external area is
``A_ext = (1/π) ∮ VPA(ω) dω`` (Eq. 68), its external form factor ``A_ext / A``
(Eq. 67) and its internal form factor ``F_int = 1 − A_ext / A`` (Eq. 66).
With ``D`` equal-area directions (solid angle ``4π / D`` each) the integral is
``A_ext ≈ (4 / D) Σ_k VPA(ω_k)``.

Bounds:

* upper, from SUPA ≤ VPA and ``∮ (S·ω)⁺ dω = π |S|``: ``F_int ≤ 1 − |S| / A`` (Eq. 69);
* lower, from VPA ≤ the six-sample interpolation and
  ``∮ upper dω = π Σ_k P_k`` (Eqs. 70, 71): ``F_int ≥ max(0, 1 − Σ_k P_k / A)`` (Eq. 72).

With the NUPA samples ``P_k`` on a box's axes this lower bound is always 0:
``Σ_k P_k = Σ_i A_i (|n_x| + |n_y| + |n_z|) ≥ Σ_i A_i = A``. It can only be
positive with the box-capped samples ``P̂_k = min(P_k, side area)`` of Eq. 52,
which bound the VPA only as the thesis claims (Eq. 54); both are reported.

Discretisation. ``A_ext`` is a quadrature, the bounds are exact integrals, so
``F_int`` may leave ``[lower, upper]`` by the quadrature error. Measured here:
the worst error of ``(4/D) Σ_k (n·ω_k)⁺`` against its integral 1, over 2,000
random unit ``n``, is 0.0063 for 484 stratified directions (0.026 for 100,
0.0033 for 1,024; 0.0013 for 484 Fibonacci directions), below ``3.5 / D``. A
VPA is a sum of such clipped lobes (cut further by occlusion), so the default
tolerance is ``4 / D``. When the SUPA sums over the same directions are
given, the like-for-like bound ``1 − (4/D) Σ_k SUPA(ω_k) / A`` is also
reported: ``F_int`` exceeds it (beyond rounding) exactly when ``Σ_k VPA(ω_k) <
Σ_k SUPA(ω_k)``, i.e. only through SUPA > VPA exceptions among the sampled
directions.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pandas as pd

from harness.errors import HarnessError
from harness.mesh import Mesh
from harness.tree import ClusterTree

log = logging.getLogger(__name__)

#: Relative rounding allowance for the like-for-like (discrete) bound.
ROUNDING = 1e-12


def default_tolerance(n_dirs: int) -> float:
    """Quadrature tolerance on ``F_int`` for ``n_dirs`` equal-area directions: ``4 / n_dirs``."""
    return 4.0 / n_dirs


def internal_form_factors(
    A: np.ndarray,
    S: np.ndarray,
    nupa_obb: np.ndarray,
    vpa_sum: np.ndarray,
    n_dirs: int,
    side_areas: np.ndarray | None = None,
    supa_sum: np.ndarray | None = None,
    tol: float | None = None,
) -> pd.DataFrame:
    """Internal form factor of every cluster and its bounds (Eqs. 66–72).

    Parameters
    ----------
    A : (C,) float
        Cluster areas.
    S : (C, 3) float
        Sum-area normals.
    nupa_obb : (C, 6) float
        NUPA samples along +x, −x, +y, −y, +z, −z of each cluster's box.
    vpa_sum : (C,) float
        Σ_k VPA(ω_k) over an equal-area direction set.
    n_dirs : int
        D, the number of directions in that set.
    side_areas : (C, 3) float, optional
        Box side areas ⊥ x, y, z; adds the Eq. 52 lower bound ``F_lower_box``.
    supa_sum : (C,) float, optional
        Σ_k (S·ω_k)⁺ over the same directions; adds ``F_upper_disc`` / ``above_disc``.
    tol : float, optional
        Allowance for the quadrature error (default :func:`default_tolerance`).

    Returns
    -------
    DataFrame
        One row per cluster: ``cluster``, ``A``, ``abs_S``, ``A_ext``, ``F_int``,
        ``F_upper`` (Eq. 69), ``F_lower`` (Eq. 72, NUPA samples),
        [``F_lower_box`` (Eq. 72 with the Eq. 52 samples)], ``width`` (upper minus
        the tightest lower bound), ``above`` / ``below`` (``F_int`` beyond a bound
        by more than ``tol``), ``outside``, [``F_upper_disc``, ``above_disc``].
        Clusters of zero area get NaN values and no flags.

    Raises
    ------
    HarnessError
        Mismatched shapes or a non-positive ``n_dirs``.
    """
    A = np.asarray(A, dtype=np.float64).reshape(-1)
    C = len(A)
    S = _shaped(S, (C, 3), "S")
    P = _shaped(nupa_obb, (C, 6), "nupa_obb")
    vsum = _shaped(vpa_sum, (C,), "vpa_sum")
    if isinstance(n_dirs, bool) or int(n_dirs) != n_dirs or n_dirs < 1:
        raise HarnessError(f"n_dirs must be a positive integer, got {n_dirs!r}")
    tol = default_tolerance(int(n_dirs)) if tol is None else float(tol)
    ok = A > 0
    inv_a = np.where(ok, 1.0 / np.where(ok, A, 1.0), np.nan)
    a_ext = 4.0 / n_dirs * vsum
    abs_s = np.linalg.norm(S, axis=1)
    f_int = 1.0 - a_ext * inv_a
    f_up = 1.0 - abs_s * inv_a
    f_lo = np.maximum(0.0, 1.0 - P.sum(axis=1) * inv_a)
    out = {
        "cluster": np.arange(C),
        "A": A,
        "abs_S": abs_s,
        "A_ext": a_ext,
        "F_int": f_int,
        "F_upper": f_up,
        "F_lower": f_lo,
    }
    lower = f_lo
    if side_areas is not None:
        side = _shaped(side_areas, (C, 3), "side_areas")
        capped = np.minimum(P, np.repeat(side, 2, axis=1))
        out["F_lower_box"] = lower = np.maximum(0.0, 1.0 - capped.sum(axis=1) * inv_a)
    with np.errstate(invalid="ignore"):
        out["width"] = f_up - lower
        out["above"] = ok & (f_int > f_up + tol)
        out["below"] = ok & (f_int < lower - tol)
        out["outside"] = out["above"] | out["below"]
        if supa_sum is not None:
            ssum = _shaped(supa_sum, (C,), "supa_sum")
            f_disc = 1.0 - 4.0 / n_dirs * ssum * inv_a
            out["F_upper_disc"] = f_disc
            out["above_disc"] = ok & (f_int > f_disc + ROUNDING)
    df = pd.DataFrame(out)
    df.attrs["tol"] = tol
    df.attrs["n_dirs"] = int(n_dirs)
    return df


def _shaped(x: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != shape:
        raise HarnessError(f"{name} must have shape {shape}, got {a.shape}")
    return a


def form_factors(
    mesh: Mesh,
    tree: ClusterTree,
    dirs: np.ndarray,
    tol: float | None = None,
    **vpa_options: Any,
) -> pd.DataFrame:
    """Internal form factors of every cluster of a mesh, VPA from the ray engine.

    Parameters
    ----------
    mesh : Mesh
    tree : ClusterTree
    dirs : (D, 3) float
        An equal-area direction set (e.g. ``sphere_directions``).
    tol : float, optional
        See :func:`internal_form_factors`.
    **vpa_options
        Keywords of :func:`harness.vpa.vpa_blocks` (``estimator``, ``samples``, ``seed``,
        ``threads``, ``block``).

    Returns
    -------
    DataFrame
        :func:`internal_form_factors` with box and SUPA columns, plus ``depth``
        and ``n_faces``.
    """
    from harness.attributes import compute_attributes
    from harness.estimators import supa
    from harness.vpa import vpa_blocks

    attrs = compute_attributes(mesh, tree)
    vsum = np.zeros(tree.n_nodes)
    ssum = np.zeros(tree.n_nodes)
    d = np.asarray(dirs, dtype=np.float64)
    for sl, v, _, _ in vpa_blocks(mesh, tree, d, **vpa_options):
        vsum += v.sum(axis=1)
        ssum += supa(attrs, d[sl]).sum(axis=1)
    df = internal_form_factors(
        attrs.A, attrs.S, attrs.nupa_obb, vsum, len(d), attrs.side_areas, ssum, tol
    )
    df["depth"] = tree.depth
    df["n_faces"] = tree.sizes
    log.info(
        "%s: %d clusters, %d outside the bounds (tol %.3g), %d above the discrete SUPA bound",
        mesh.name, len(df), int(df["outside"].sum()), df.attrs["tol"],
        int(df["above_disc"].sum()),
    )  # fmt: skip
    return df


def summarize_form_factors(df: pd.DataFrame, depth: np.ndarray | None = None) -> pd.DataFrame:
    """Fraction of clusters outside the bounds, and the bound width, per model and depth.

    Parameters
    ----------
    df : DataFrame
        From :func:`internal_form_factors` (several models may be concatenated
        with a ``model`` column).
    depth : (C,) int, optional
        Node depth of each row; defaults to the ``depth`` column.

    Returns
    -------
    DataFrame
        One row per (``model``, ``depth``): ``n``, ``n_above``, ``n_below``,
        ``frac_outside``, ``model_frac_outside`` (over all of the model's
        clusters), ``width_mean``, ``width_median``, ``width_p90``,
        ``width_max``, ``F_int_mean``. Zero-area clusters are left out.
    """
    d = _with_depth(df, depth)
    g = d.groupby(["model", "depth"], sort=True)
    out = pd.DataFrame(
        {
            "n": g.size(),
            "n_above": g["above"].sum(),
            "n_below": g["below"].sum(),
            "width_mean": g["width"].mean(),
            "width_median": g["width"].median(),
            "width_p90": g["width"].quantile(0.9),
            "width_max": g["width"].max(),
            "F_int_mean": g["F_int"].mean(),
        }
    ).reset_index()
    out["frac_outside"] = (out["n_above"] + out["n_below"]) / out["n"]
    per_model = d.groupby("model")["outside"].mean()
    out["model_frac_outside"] = out["model"].map(per_model)
    return out


def width_histogram(
    df: pd.DataFrame, depth: np.ndarray | None = None, bins: int = 10
) -> pd.DataFrame:
    """Histogram of the bound width ``F_upper − F_lower`` (over [0, 1]) per model and depth.

    Returns
    -------
    DataFrame
        Tidy rows ``model``, ``depth``, ``bin_lo``, ``bin_hi``, ``count``.
    """
    d = _with_depth(df, depth)
    edges = np.linspace(0.0, 1.0, bins + 1)
    rows = []
    for (model, dep), grp in d.groupby(["model", "depth"], sort=True):
        counts, _ = np.histogram(np.clip(grp["width"].to_numpy(), 0.0, 1.0), bins=edges)
        for k in range(bins):
            rows.append((model, dep, edges[k], edges[k + 1], int(counts[k])))
    return pd.DataFrame(rows, columns=["model", "depth", "bin_lo", "bin_hi", "count"])


def _with_depth(df: pd.DataFrame, depth: np.ndarray | None) -> pd.DataFrame:
    d = df.copy()
    if depth is not None:
        dep = np.asarray(depth)
        if dep.shape != (len(d),):
            raise HarnessError(f"depth must have shape ({len(d)},), got {dep.shape}")
        d["depth"] = dep
    elif "depth" not in d.columns:
        raise HarnessError("form factors: no depth given and no 'depth' column")
    if "model" not in d.columns:
        d["model"] = ""
    return d[d["A"] > 0]
