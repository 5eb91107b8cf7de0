"""End-to-end error of a radiosity solution against the reference, in L1, L2 and L∞.

With face areas ``A_i`` (faces of zero area are left out), weights
``w_i = A_i / Σ_k A_k``, the reference's area-weighted mean radiosity per channel
``M_c = Σ_i w_i R_ic`` and the error ``e_ic = B_ic − R_ic``:

* ``L1_c   = Σ_i w_i |e_ic| / M_c``
* ``L2_c   = √(Σ_i w_i e_ic²) / M_c``
* ``Linf_c = max_i |e_ic| / M_c``

for the channels ``c ∈ {r, g, b}`` and for luminance ``Y = 0.2126 r + 0.7152 g +
0.0722 b`` (Rec. 709; ``e_Y`` and ``M_Y`` are the luminance of ``e`` and of the
reference, so the ``Y`` norms measure the luminance error, not an average of
channel norms). The keys without a channel (``L1``, ``L2``, ``Linf``) are the
luminance ones.

The reference's own noise ``σ_ic`` (standard error per face) goes through the same
formulas with ``σ`` in place of ``|e|`` (``noise_L1_c`` …); for luminance
``σ_Y = Σ_c k_c σ_c``, an upper bound since the channels share rays. A solution
that equals the truth still differs from a noisy reference by about the noise
(``L2`` error ≈ ``noise_L2``), so an error at most :data:`NOISE_FACTOR` times the
noise in the same norm is flagged ``below_noise_<norm>``: the reference cannot
resolve it.

Area weighting lets large faces hide small ones (the walls of a room hide the statue
in it), so :func:`breakdown` gives the luminance norms per *group*, each relative to
that group's own mean: the whole scene, each object, and each object's brightness
quintiles (its faces ranked by the reference's luminance into five classes of equal
area, darkest first), with the group's signed bias ``Σ w e_Y / M_Y`` beside them.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

LUMA = np.array([0.2126, 0.7152, 0.0722])
CHANNELS = ("r", "g", "b", "Y")
NORMS = ("L1", "L2", "Linf")
NOISE_FACTOR = 2.0


def _norms(x: np.ndarray, w: np.ndarray, mean: np.ndarray) -> dict[str, np.ndarray]:
    """L1, L2, L∞ of non-negative ``x`` (n, k), weights ``w`` (n,), relative to ``mean`` (k,)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return {
            "L1": (w @ x) / mean,
            "L2": np.sqrt(w @ (x * x)) / mean,
            "Linf": x.max(axis=0) / mean,
        }


def compare(
    B: np.ndarray, B_ref: np.ndarray, areas: np.ndarray, noise: np.ndarray | None = None
) -> dict[str, float]:
    """Relative, area-weighted L1 / L2 / L∞ errors of ``B`` against ``B_ref`` (module docstring).

    Parameters
    ----------
    B, B_ref : (F, 3) float
        Per-face RGB radiosity, same faces in the same order.
    areas : (F,) float
    noise : (F, 3) float, optional
        The reference's standard error per face.

    Returns
    -------
    dict
        ``<norm>_<channel>`` errors for norm in L1, L2, Linf and channel in r, g, b, Y;
        ``<norm>`` = the Y value; ``mean_ref_<channel>``; with ``noise``:
        ``noise_<norm>_<channel>``, ``noise_<norm>`` and ``below_noise_<norm>`` (bool).
        ``faces`` counts the faces compared.
    """
    B = np.asarray(B, dtype=np.float64)
    R = np.asarray(B_ref, dtype=np.float64)
    a = np.asarray(areas, dtype=np.float64)
    if B.shape != R.shape or B.ndim != 2 or B.shape[1] != 3 or a.shape != (len(B),):
        raise ValueError(
            f"compare: need B, B_ref (F, 3) and areas (F,), got {B.shape}, {R.shape}, {a.shape}"
        )
    keep = a > 0
    w = a[keep] / a[keep].sum()

    def with_luma(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, (x @ LUMA)[:, None]], axis=1)

    mean = w @ with_luma(R[keep])
    if not mean[3] > 0:
        from harness.errors import HarnessError

        raise HarnessError("compare: the reference is black (mean luminance 0): no relative error")
    err = np.abs(with_luma(B[keep] - R[keep]))
    out: dict[str, float] = {"faces": int(keep.sum())}
    for c, m in zip(CHANNELS, mean, strict=True):
        out[f"mean_ref_{c}"] = float(m)
    for norm, vals in _norms(err, w, mean).items():
        for c, v in zip(CHANNELS, vals, strict=True):
            out[f"{norm}_{c}"] = float(v)
        out[norm] = out[f"{norm}_Y"]
    if noise is not None:
        s = np.asarray(noise, dtype=np.float64)[keep]
        s = np.concatenate([s, (s @ LUMA)[:, None]], axis=1)  # σ_Y = Σ k_c σ_c
        for norm, vals in _norms(s, w, mean).items():
            for c, v in zip(CHANNELS, vals, strict=True):
                out[f"noise_{norm}_{c}"] = float(v)
            out[f"noise_{norm}"] = out[f"noise_{norm}_Y"]
            out[f"below_noise_{norm}"] = bool(out[norm] <= NOISE_FACTOR * out[f"noise_{norm}"])
    return out


QUINTILES = 5


def _group_row(e: np.ndarray, r: np.ndarray, a: np.ndarray, s: np.ndarray | None) -> dict:
    """Luminance norms of one group: errors ``e``, reference ``r``, areas ``a`` (n,)."""
    w = a / a.sum()
    m = float(w @ r)
    # a black group (reflectance 0, no emission) has no relative error: NaN, not a crash
    inv = 1.0 / m if m > 0 else float("nan")
    ae = np.abs(e)
    row = {
        "faces": len(e),
        "area": float(a.sum()),
        "mean_ref": m,
        "bias": float(w @ e) * inv,
        "L1": float(w @ ae) * inv,
        "L2": float(np.sqrt(w @ (e * e))) * inv,
        "Linf": float(ae.max()) * inv,
    }
    if s is not None:
        row["noise_L1"] = float(w @ s) * inv
        row["noise_L2"] = float(np.sqrt(w @ (s * s))) * inv
    return row


def breakdown(
    B: np.ndarray,
    B_ref: np.ndarray,
    areas: np.ndarray,
    objects: np.ndarray,
    noise: np.ndarray | None = None,
    quintiles: int = QUINTILES,
) -> pd.DataFrame:
    """Object-relative luminance errors per object and per brightness quintile (module doc).

    Parameters
    ----------
    B, B_ref : (F, 3) float
    areas : (F,) float
    objects : (F,) str or int
        Object of each face.
    noise : (F, 3) float, optional
    quintiles : int
        Brightness classes per object.

    Returns
    -------
    pandas.DataFrame
        One row per group: ``scope`` ("all", "object", "quintile"), ``object`` ("" for
        all), ``quintile`` (1 = darkest, 0 for whole groups), ``faces``, ``area``,
        ``mean_ref``, ``bias``, ``L1``, ``L2``, ``Linf`` (and ``noise_L1``, ``noise_L2``).
    """
    a = np.asarray(areas, dtype=np.float64)
    keep = a > 0
    e = (np.asarray(B, np.float64) - np.asarray(B_ref, np.float64))[keep] @ LUMA
    r = np.asarray(B_ref, np.float64)[keep] @ LUMA
    s = None if noise is None else np.asarray(noise, np.float64)[keep] @ LUMA
    obj = np.asarray(objects).astype(str)[keep]
    a = a[keep]

    def sub(m):
        return _group_row(e[m], r[m], a[m], None if s is None else s[m])

    rows = [{"scope": "all", "object": "", "quintile": 0, **sub(np.ones(len(a), bool))}]
    for name in dict.fromkeys(obj):
        m = obj == name
        rows.append({"scope": "object", "object": name, "quintile": 0, **sub(m)})
        idx = np.flatnonzero(m)
        order = idx[np.argsort(r[idx], kind="stable")]
        cum = np.cumsum(a[order]) - 0.5 * a[order]
        cls = np.minimum((cum / a[order].sum() * quintiles).astype(np.int64), quintiles - 1)
        for q in range(quintiles):
            mq = np.zeros(len(a), bool)
            mq[order[cls == q]] = True
            if mq.any():
                rows.append({"scope": "quintile", "object": name, "quintile": q + 1, **sub(mq)})
    return pd.DataFrame(rows)


def as_table(result: dict[str, float]) -> pd.DataFrame:
    """The errors of :func:`compare` as a tidy table: one row per (norm, channel).

    Columns: ``norm``, ``channel``, ``error``, ``noise`` (NaN without noise), ``below_noise``.
    """
    rows = []
    for norm in NORMS:
        for c in CHANNELS:
            noise = result.get(f"noise_{norm}_{c}", np.nan)
            rows.append(
                {
                    "norm": norm,
                    "channel": c,
                    "error": result[f"{norm}_{c}"],
                    "noise": noise,
                    "below_noise": bool(result[f"{norm}_{c}"] <= NOISE_FACTOR * noise),
                }
            )
    return pd.DataFrame(rows)
