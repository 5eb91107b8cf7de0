"""Markdown reports: tables, figures (PNG + PDF) and thesis claims with one-line verdicts.

A :class:`Report` collects Markdown blocks for one experiment folder
(``results/<name>/``) and writes ``report.md`` at the end; figures and CSVs are
written as they are added. Every write goes through :mod:`harness.io`
(temporary file + rename), so an interrupted run never leaves a half file.

Each reproduced result is written as a *claim*: the thesis's statement of the
result, what was measured, and a verdict from :func:`verdict` — "reproduced"
when the measurement is within a stated tolerance of the thesis's number,
otherwise "differs by X".
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from harness.envinfo import environment
from harness.io import atomic_path, atomic_write_csv, atomic_write_json, atomic_write_text
from harness.models import search_path_setting


def format_value(v: Any, floatfmt: str = ".4g") -> str:
    """One table cell: floats by ``floatfmt``, NaN as an em dash, the rest by ``str``."""
    if isinstance(v, bool | np.bool_):
        return "yes" if v else "no"
    if isinstance(v, float | np.floating):
        return "—" if not np.isfinite(v) else format(float(v), floatfmt)
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "—"
    return str(v).replace("|", "\\|")


def markdown_table(df: pd.DataFrame, floatfmt: str | dict[str, str] = ".4g") -> str:
    """A DataFrame as a GitHub Markdown table (numbers right-aligned).

    Parameters
    ----------
    df : DataFrame
        Rows and columns as shown; the index is not written.
    floatfmt : format spec for floats, or a dict column -> spec (default ".4g").
    """
    cols = [str(c) for c in df.columns]
    fmts = {c: (floatfmt.get(c, ".4g") if isinstance(floatfmt, dict) else floatfmt) for c in cols}
    numeric = [pd.api.types.is_numeric_dtype(df[c]) for c in df.columns]
    head = "| " + " | ".join(c.replace("|", "\\|") for c in cols) + " |"
    rule = "| " + " | ".join("---:" if n else "---" for n in numeric) + " |"
    rows = [
        "| " + " | ".join(format_value(v, fmts[c]) for c, v in zip(cols, row, strict=True)) + " |"
        for row in df.itertuples(index=False, name=None)
    ]
    return "\n".join([head, rule, *rows])


def verdict(
    measured: float, thesis: float, rel_tol: float = 0.25, abs_tol: float = 0.0, unit: str = ""
) -> str:
    """One-line verdict comparing a measured number with the thesis's.

    "reproduced" when ``|measured − thesis| <= max(abs_tol, rel_tol · |thesis|)``,
    else "differs by X" with the signed difference and the ratio.

    Parameters
    ----------
    measured, thesis : float
    rel_tol : relative tolerance (default 25 %).
    abs_tol : absolute tolerance (in the quantity's own unit).
    unit : appended to the numbers (e.g. "%", " pp").
    """
    if not np.isfinite(measured):
        return "not measured"
    diff = measured - thesis
    tol = max(abs_tol, rel_tol * abs(thesis))
    if abs(diff) <= tol:
        return f"reproduced ({measured:.3g}{unit} vs {thesis:.3g}{unit}, within {tol:.2g}{unit})"
    ratio = f", ×{measured / thesis:.2f}" if thesis else ""
    return (
        f"differs by {diff:+.3g}{unit} ({measured:.3g}{unit} vs thesis {thesis:.3g}{unit}{ratio})"
    )


def qualitative(holds: bool, detail: str) -> str:
    """Verdict for a qualitative claim: "reproduced (detail)" or "differs (detail)"."""
    return f"{'reproduced' if holds else 'differs'} ({detail})"


def save_figure(fig: Figure, out_dir: str | Path, stem: str, dpi: int = 130) -> tuple[Path, Path]:
    """Write ``fig`` as ``<stem>.png`` and ``<stem>.pdf`` under ``out_dir`` (atomically)."""
    out = Path(out_dir)
    paths = (out / f"{stem}.png", out / f"{stem}.pdf")
    for p in paths:
        with atomic_path(p, suffix=p.suffix) as tmp:
            fig.savefig(tmp, dpi=dpi)
    return paths


@dataclass
class Report:
    """Markdown report of one experiment, written under ``out_dir``.

    Attributes
    ----------
    out_dir : Path
        The experiment's folder (``results/<name>``).
    title : str
    blocks : list of str
        Markdown blocks in order.
    verdicts : list of (claim, verdict) pairs, for the index report.
    """

    out_dir: Path
    title: str
    blocks: list[str] = field(default_factory=list)
    verdicts: list[tuple[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(f"{'#' * level} {text}")

    def text(self, markdown: str) -> None:
        self.blocks.append(markdown.strip())

    def table(
        self,
        df: pd.DataFrame,
        caption: str = "",
        csv: str | None = None,
        floatfmt: str | dict[str, str] = ".4g",
    ) -> None:
        """Add ``df`` as a Markdown table (and write it as ``<csv>.csv`` if named)."""
        if csv:
            self.csv(df, csv)
            caption = (
                f"{caption} ([{csv}.csv]({csv}.csv))" if caption else f"[{csv}.csv]({csv}.csv)"
            )
        if caption:
            self.blocks.append(f"*{caption.strip()}*")
        self.blocks.append(markdown_table(df, floatfmt))

    def csv(self, df: pd.DataFrame, name: str) -> Path:
        """Write ``df`` as ``<name>.csv`` in the folder."""
        path = self.out_dir / f"{name}.csv"
        atomic_write_csv(path, df)
        return path

    def figure(self, fig: Figure, stem: str, caption: str) -> None:
        """Save ``fig`` as PNG and PDF and embed the PNG with ``caption``."""
        save_figure(fig, self.out_dir, stem)
        self.blocks.append(f"![{caption}]({stem}.png)\n\n*{caption}* ([PDF]({stem}.pdf))")

    def claim(self, thesis: str, measured: str, result: str) -> None:
        """The thesis's statement of a result beside ours, with a one-line verdict."""
        self.verdicts.append((thesis, result))
        self.blocks.append(
            f"> **Thesis:** {thesis.strip()}\n>\n> **Measured:** {measured.strip()}\n>\n"
            f"> **Verdict:** {result.strip()}"
        )

    def markdown(self) -> str:
        return f"# {self.title}\n\n" + "\n\n".join(self.blocks) + "\n"

    def write(self, name: str = "report.md") -> Path:
        """Write ``report.md`` and ``verdicts.json`` (for the index); returns the report path."""
        path = self.out_dir / name
        atomic_write_text(path, self.markdown())
        atomic_write_json(
            self.out_dir / "verdicts.json",
            {"title": self.title, "verdicts": [list(v) for v in self.verdicts]},
        )
        return path


def write_run_info(config: Any, out_dir: str | Path, **extra: Any) -> None:
    """Save the resolved config (``config.json``) and environment (``env.json``) of a run."""
    out = Path(out_dir)
    atomic_write_json(out / "config.json", config.to_dict())
    atomic_write_json(
        out / "env.json",
        {**environment(), "model_path": search_path_setting(), **extra},
    )


def read_verdicts(out_dir: str | Path) -> dict[str, Any]:
    """The ``verdicts.json`` a :class:`Report` wrote (empty if none)."""
    p = Path(out_dir) / "verdicts.json"
    if not p.is_file():
        return {"title": Path(out_dir).name, "verdicts": []}
    return json.loads(p.read_text())
