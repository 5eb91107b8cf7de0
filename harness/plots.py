"""Figures of the chapter, each a function of one tidy DataFrame returning a matplotlib Figure.

Every function builds a :class:`matplotlib.figure.Figure` directly (no pyplot
state, no backend needed), gives it a title, axis labels with units and a
legend, and puts the model and estimator names in the caption line
(``Figure.texts``). Saving is the report writer's job (:mod:`harness.report`).

Column conventions (one row per observation):

* ``model`` — model spec; ``cluster`` — node id; ``label`` — human name of a
  chosen cluster ("small flat", ...); ``depth`` — node depth (root 0).
* ``bound`` / ``strategy`` / ``quantity`` — which curve a row belongs to.
* errors are fractions of the cluster's area (dimensionless, "/ A").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from harness.errors import HarnessError

#: Fixed colours so a quantity looks the same in every figure.
COLORS = {
    "upper": "tab:red",
    "lower": "tab:blue",
    "width": "tab:purple",
    "actual": "tab:gray",
    "nupa": "tab:gray",
    "vpa": "tab:gray",
    "supa": "tab:blue",
    "upper_obb": "tab:red",
    "upper_obb_box": "tab:orange",
    "upper_aabb": "tab:green",
    "projected_box": "tab:brown",
}

#: Colours by position for quantities without a fixed colour (actual, lower, upper, ...).
PALETTE = ("tab:gray", "tab:blue", "tab:red", "tab:green", "tab:orange")

BOUND_NAMES = {
    "upper": "upper − actual (sampled upper bound)",
    "lower": "actual − lower (SUPA lower bound)",
    "width": "upper − lower",
}

STRATEGY_NAMES = {
    "upper_obb": "OBB axis samples",
    "upper_obb_box": "OBB samples clipped to box sides",
    "upper_aabb": "AABB axis samples",
    "projected_box": "projected OBB",
}


def _require(df: pd.DataFrame, columns: list[str], what: str) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise HarnessError(f"{what}: data frame lacks column(s) {', '.join(missing)}")
    if df.empty:
        raise HarnessError(f"{what}: data frame is empty")


def _caption(fig: Figure, text: str) -> None:
    engine = fig.get_layout_engine()
    if engine is not None:
        engine.set(rect=(0.0, 0.05, 1.0, 0.95))  # keep the caption clear of the axes
    fig.text(0.5, 0.005, text, ha="center", va="bottom", fontsize=8, wrap=True)


def _grid(n: int, width: float = 5.0, height: float = 3.6, ncols: int | None = None):
    ncols = ncols or min(n, 2)
    nrows = -(-n // ncols)
    fig = Figure(figsize=(width * ncols, height * nrows + 0.6), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[n:]:
        ax.set_visible(False)
    return fig, axes[:n]


def _binned_mean(x: np.ndarray, y: np.ndarray, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``y`` in ``bins`` equal-width bins of ``x`` (empty bins dropped)."""
    edges = np.linspace(x.min(), x.max(), bins + 1)
    idx = np.clip(np.digitize(x, edges) - 1, 0, bins - 1)
    cnt = np.bincount(idx, minlength=bins)
    tot = np.bincount(idx, weights=y, minlength=bins)
    keep = cnt > 0
    mid = 0.5 * (edges[1:] + edges[:-1])
    return mid[keep], tot[keep] / cnt[keep]


#: Above this depth :func:`plot_rms_vs_depth` uses a log depth axis.
LOG_DEPTH = 100


def plot_rms_vs_depth(
    df: pd.DataFrame, bounds: tuple[str, ...] = ("upper", "lower"), title: str | None = None
) -> Figure:
    """RMS bound error over all directions vs node depth (Figs. 56, 57).

    Parameters
    ----------
    df : DataFrame
        Columns ``model, cluster, depth, bound, rms`` (``rms`` = RMS over the
        directions of the bound's error divided by the cluster's area); one
        row per (cluster, bound). Optional ``estimator`` / ``ndirs`` columns go
        into the caption.
    bounds : which ``bound`` values to draw (one colour each).

    Returns
    -------
    Figure with one panel per model: every cluster as a faint dot, the mean
    per depth as a line. A panel whose hierarchy is deeper than :data:`LOG_DEPTH`
    (e.g. fandisk's chains, depth > 1,000) plots depth + 1 on a log axis, so its
    shallow levels, where the error is, are not squeezed against the left edge.
    """
    _require(df, ["model", "depth", "bound", "rms"], "plot_rms_vs_depth")
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _grid(len(models))
    for ax, model in zip(axes, models, strict=True):
        sub = df[df["model"] == model]
        log_x = sub["depth"].max() > LOG_DEPTH
        shift = 1 if log_x else 0
        for b in bounds:
            s = sub[sub["bound"] == b]
            if s.empty:
                continue
            c = COLORS.get(b, None)
            ax.scatter(s["depth"] + shift, s["rms"], s=2, alpha=0.15, color=c, linewidths=0)
            mean = s.groupby("depth")["rms"].mean()
            ax.plot(mean.index + shift, mean.values, color=c, lw=1.5,
                    label=f"{BOUND_NAMES.get(b, b)}")  # fmt: skip
        ax.set_title(model)
        if log_x:
            ax.set_xscale("log")
            ax.set_xlabel("node depth + 1 (root = 1, log scale)")
        else:
            ax.set_xlabel("node depth (root = 0)")
        ax.set_ylabel("RMS error over directions / cluster area")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=8, loc="upper right")
    names = " and ".join(BOUND_NAMES.get(b, b) for b in bounds)
    fig.suptitle(title or f"Bound error over the whole hierarchy: {names}")
    extra = _meta(df)
    _caption(fig, f"Models: {', '.join(models)}. Dots: clusters; lines: mean per depth.{extra}")
    return fig


def _meta(df: pd.DataFrame) -> str:
    parts = []
    for col, name in (
        ("estimator", "estimator"),
        ("upper_estimator", "upper bound"),
        ("ndirs", "directions"),
    ):
        if col in df.columns:
            vals = ", ".join(str(v) for v in dict.fromkeys(df[col]))
            parts.append(f"{name}: {vals}")
    return (" " + "; ".join(parts) + ".") if parts else ""


def plot_error_vs_cos(
    df: pd.DataFrame,
    hue: str = "bound",
    title: str | None = None,
    bins: int = 40,
    ylabel: str = "bound error / cluster area",
) -> Figure:
    """Error against cos θ to the cluster box's up (z) axis (Figs. 60–62, 65).

    Parameters
    ----------
    df : DataFrame
        Columns ``model, cluster, label, cos_theta, error`` and the ``hue``
        column (``bound`` for Figs. 60–62, ``strategy`` for Fig. 65). One row
        per (cluster, direction, curve).
    hue : column that separates the overlaid curves.
    bins : number of cos θ bins for the mean line drawn over the dots.

    Returns
    -------
    Figure with one panel per (model, cluster); x runs from +1 (front) to −1 (behind).
    """
    _require(df, ["model", "cluster", "label", "cos_theta", "error", hue], "plot_error_vs_cos")
    keys = list(dict.fromkeys(zip(df["model"], df["cluster"], df["label"], strict=True)))
    fig, axes = _grid(len(keys))
    names = BOUND_NAMES if hue == "bound" else STRATEGY_NAMES
    for ax, (model, cluster, label) in zip(axes, keys, strict=True):
        sub = df[(df["model"] == model) & (df["cluster"] == cluster)]
        for h in dict.fromkeys(sub[hue]):
            s = sub[sub[hue] == h]
            x, y = s["cos_theta"].to_numpy(float), s["error"].to_numpy(float)
            c = COLORS.get(h, None)
            ax.scatter(x, y, s=3, alpha=0.25, color=c, linewidths=0)
            bx, by = _binned_mean(x, y, bins)
            ax.plot(bx, by, color=c, lw=1.5, label=names.get(h, h))
        info = ""
        if "n_faces" in sub.columns and "depth" in sub.columns:
            info = f" ({int(sub['n_faces'].iloc[0])} f, depth {int(sub['depth'].iloc[0])})"
        ax.set_title(f"{model}: {label} #{cluster}{info}", fontsize=8)
        ax.set_xlim(1.0, -1.0)
        ax.set_xlabel("cos θ to box up axis (+1 front, 0 side-on, −1 behind)")
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8)
    models = ", ".join(dict.fromkeys(df["model"]))
    fig.suptitle(title or "Bound error against direction")
    _caption(fig, f"Models: {models}. Dots: directions; lines: mean per cos θ bin.{_meta(df)}")
    return fig


def plot_pa_surfaces(df: pd.DataFrame, title: str | None = None) -> Figure:
    """Projected area as a function over the sphere, drawn as ω·PA(ω) (Figs. 63, 64).

    Parameters
    ----------
    df : DataFrame
        Columns ``i, j, x, y, z, quantity, value``: direction ``(x, y, z)`` of
        lat-long grid node ``(i, j)`` (``i`` latitude, ``j`` longitude, the
        last longitude repeating the first so the surface closes) and the
        projected area ``value`` of ``quantity`` there, in the cluster's box
        frame. Quantities are drawn in the order they appear; the last panel
        nests all of them (actual solid, bounds as wireframes).

    Returns
    -------
    Figure with one 3D panel per quantity plus the nested panel.
    """
    _require(df, ["i", "j", "x", "y", "z", "quantity", "value"], "plot_pa_surfaces")
    quantities = list(dict.fromkeys(df["quantity"]))
    n = len(quantities) + 1
    fig = Figure(figsize=(3.6 * n, 4.2), layout="constrained")
    ni, nj = int(df["i"].max()) + 1, int(df["j"].max()) + 1
    surfaces = {}
    for q in quantities:
        s = df[df["quantity"] == q].sort_values(["i", "j"])
        if len(s) != ni * nj:
            raise HarnessError(f"plot_pa_surfaces: quantity {q!r} has {len(s)} of {ni * nj} nodes")
        v = s["value"].to_numpy(float).reshape(ni, nj)
        xyz = [s[c].to_numpy(float).reshape(ni, nj) * v for c in ("x", "y", "z")]
        surfaces[q] = xyz
    lim = max(np.abs(np.stack(s)).max() for s in surfaces.values()) or 1.0
    for k, q in enumerate([*quantities, "all"]):
        ax = fig.add_subplot(1, n, k + 1, projection="3d")
        items = quantities if q == "all" else [q]
        for qq in items:
            X, Y, Z = surfaces[qq]
            c = COLORS.get(qq, PALETTE[quantities.index(qq) % len(PALETTE)])
            if q == "all" and qq != quantities[0]:
                ax.plot_wireframe(X, Y, Z, color=c, lw=0.4, alpha=0.6, label=qq)
            else:
                ax.plot_surface(X, Y, Z, color=c, alpha=0.85 if q != "all" else 0.5, lw=0, label=qq)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(-lim, lim)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("box x")
        ax.set_ylabel("box y")
        ax.set_zlabel("box z (up)")
        ax.set_title("all nested" if q == "all" else q, fontsize=9)
        if q == "all":
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(title or "Projected area over the sphere, ω·PA(ω)")
    _caption(fig, f"Axes in model units² (normalised model).{_meta(df)}")
    return fig


def plot_exception_views(
    df: pd.DataFrame, views: tuple[np.ndarray, np.ndarray], title: str | None = None
) -> Figure:
    """A cluster seen orthographically along two view directions, offending faces marked (Fig. 66).

    Parameters
    ----------
    df : DataFrame
        One row per face of the cluster: ``face``, corner coordinates
        ``x0, y0, z0, x1, y1, z1, x2, y2, z2``, ``offending`` (bool: counted
        in SUPA but hidden in direction ω) and optional ``model, cluster, dx``.
    views : two (3,) float arrays
        View directions (towards the viewer): the first is ω, the second a
        rotated view.

    Returns
    -------
    Figure with two panels; faces shaded by their cosine to the view,
    back faces dark, offending faces red.
    """
    cols = [f"{a}{k}" for k in range(3) for a in "xyz"]
    _require(df, ["face", "offending", *cols], "plot_exception_views")
    tri = df[cols].to_numpy(float).reshape(-1, 3, 3)
    bad = df["offending"].to_numpy(bool)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    fig, axes = _grid(2, width=4.6, height=4.6)
    for ax, view, name in zip(axes, views, ("view along ω", "rotated view"), strict=True):
        w = np.asarray(view, float) / np.linalg.norm(view)
        u = np.cross(w, [0.0, 0.0, 1.0] if abs(w[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(w, u)
        depth = tri.mean(axis=1) @ w
        order = np.argsort(depth)  # far first (painter's algorithm)
        poly = np.stack([tri @ u, tri @ v], axis=-1)[order]
        cosv = (nrm @ w)[order]
        shade = np.clip(cosv, 0, 1)
        colors = np.where(
            bad[order, None],
            np.array([[0.85, 0.1, 0.1, 1.0]]),
            np.column_stack([0.25 + 0.7 * shade] * 3 + [np.ones(len(shade))]),
        )
        ax.add_collection(PolyCollection(poly, facecolors=colors, edgecolors="k", linewidths=0.1))
        ax.autoscale_view()
        ax.set_aspect("equal")
        ax.set_title(f"{name} ({w[0]:+.2f}, {w[1]:+.2f}, {w[2]:+.2f})", fontsize=9)
        ax.set_xlabel("screen u (model units)")
        ax.set_ylabel("screen v (model units)")
    head = ""
    if "model" in df.columns and "cluster" in df.columns:
        head = f"{df['model'].iloc[0]}, cluster {df['cluster'].iloc[0]}"
        if "dx" in df.columns:
            head += f", Δx = {float(df['dx'].iloc[0]):.4f}"
    fig.suptitle(title or f"SUPA/VPA exception: {head}")
    _caption(
        fig,
        f"{int(bad.sum())} of {len(bad)} faces (red) face ω and count in SUPA but are hidden "
        f"within the cluster. Orthographic; shading = cos to the view.{_meta(df)}",
    )
    return fig


def plot_exception_rates(df: pd.DataFrame, title: str | None = None) -> Figure:
    """Measured vs thesis exception percentages per model and threshold (Table 4 as bars).

    Parameters
    ----------
    df : DataFrame
        Columns ``model, threshold, source, percent`` (``source``: e.g.
        "thesis", "all nodes, centroid", ...).
    """
    _require(df, ["model", "threshold", "source", "percent"], "plot_exception_rates")
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _grid(len(models), width=4.2, height=3.4, ncols=min(len(models), 4))
    sources = list(dict.fromkeys(df["source"]))
    width = 0.8 / max(len(sources), 1)
    for ax, model in zip(axes, models, strict=True):
        sub = df[df["model"] == model]
        ts = sorted(dict.fromkeys(df["threshold"]))
        for k, src in enumerate(sources):
            s = sub[sub["source"] == src].set_index("threshold").reindex(ts)
            ax.bar(
                np.arange(len(ts)) + (k - (len(sources) - 1) / 2) * width,
                s["percent"],
                width,
                label=src,
            )
        ax.set_xticks(np.arange(len(ts)), [f"Δx > {t:g}" for t in ts])
        ax.set_ylabel("exceptions (% of pairs)")
        ax.set_title(model, fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(title or "SUPA/VPA bounds exceptions (Table 4)")
    _caption(fig, f"Pairs = (cluster, direction).{_meta(df)}")
    return fig


def plot_ff_width_vs_depth(df: pd.DataFrame, title: str | None = None, bins: int = 30) -> Figure:
    """Internal form factor bound width (upper − lower) against node depth, as a 2D histogram.

    Parameters
    ----------
    df : DataFrame
        Columns ``model, depth, width`` (one row per cluster; ``width`` =
        ``F_int`` upper bound − lower bound, dimensionless in [0, 1]; NaN rows,
        from zero-area clusters, are left out).
    """
    _require(df, ["model", "depth", "width"], "plot_ff_width_vs_depth")
    models = list(dict.fromkeys(df["model"]))
    fig, axes = _grid(len(models), width=4.2, height=3.4, ncols=min(len(models), 4))
    for ax, model in zip(axes, models, strict=True):
        s = df[(df["model"] == model) & np.isfinite(df["width"])]  # zero-area clusters: NaN
        d = s["depth"].to_numpy(float)
        w = s["width"].to_numpy(float)
        h = ax.hist2d(
            d, w, bins=(min(bins, int(d.max()) + 1), bins), cmin=1, cmap="viridis", norm="log"
        )
        fig.colorbar(h[3], ax=ax, label="clusters")
        ax.set_xlabel("node depth (root = 0)")
        ax.set_ylabel("F_int bound width (upper − lower)")
        ax.set_title(model, fontsize=9)
    fig.suptitle(title or "Internal form factor bounds: width vs depth")
    _caption(fig, f"Bounds: Eq. 69 (SUPA) above, Eq. 72 (six samples) below.{_meta(df)}")
    return fig


def plot_sweep(
    frame: pd.DataFrame,
    x: str,
    y: str | Sequence[str],
    group: Sequence[str] = (),
    logx: bool = False,
    logy: bool = False,
    title: str = "",
):
    """Summary metric(s) ``y`` against swept key ``x``, one line per value of ``group``.

    Parameters
    ----------
    frame : DataFrame
        A sweep's tidy summary (one row per job); rows with status other than
        ``ok`` are left out.
    x : column on the horizontal axis (numeric: sorted; else categorical, in order met).
    y : column, or columns (one panel each).
    group : columns whose value combinations get a line each (the other swept keys).
    logx, logy : logarithmic axes.
    title : figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.ticker import NullLocator

    ys = [y] if isinstance(y, str) else list(y)
    missing = [c for c in [x, *ys, *group] if c not in frame.columns]
    if missing:
        raise HarnessError(
            f"plot: column {missing[0]!r} not in the sweep summary "
            f"(columns: {', '.join(map(str, frame.columns))})"
        )
    data = frame[frame["status"] == "ok"] if "status" in frame.columns else frame
    numeric_x = pd.api.types.is_numeric_dtype(data[x])
    categories = list(dict.fromkeys(data[x].astype(str)))
    fig = Figure(figsize=(5.5 * len(ys), 4.0), layout="constrained")
    axes = fig.subplots(1, len(ys), squeeze=False)[0]
    groups = data.groupby(list(group), sort=False) if group else [((), data)]
    for ax, col in zip(axes, ys, strict=True):
        for key, part in groups:
            part = part.sort_values(x) if numeric_x else part
            xs = part[x].to_numpy() if numeric_x else [categories.index(str(v)) for v in part[x]]
            key = key if isinstance(key, tuple) else (key,)
            label = ", ".join(f"{g}={v}" for g, v in zip(group, key, strict=True)) or None
            ax.plot(xs, part[col].to_numpy(dtype=np.float64), marker="o", label=label)
        if logx and numeric_x:
            ax.set_xscale("log")
        if numeric_x:  # a sweep has few x values: label exactly those
            values = np.unique(data[x].to_numpy(dtype=np.float64))
            ax.set_xticks(values, [f"{v:g}" for v in values])
            ax.xaxis.set_minor_locator(NullLocator())
        else:
            ax.set_xticks(range(len(categories)), categories, rotation=20)
        if logy:
            ax.set_yscale("log")
        ax.set_xlabel(x)
        ax.set_ylabel(col)
        ax.grid(alpha=0.3)
        if group:
            ax.legend(fontsize="small")
    fig.suptitle(title or f"{', '.join(ys)} vs {x}")
    return fig
