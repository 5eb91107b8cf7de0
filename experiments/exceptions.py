"""``experiment = "exceptions"``: Table 4 (SUPA vs VPA bounds exceptions) and the bound checks.

Config: ``models``, ``[directions]``, ``[vpa]`` (``estimator = "none"`` traces
no rays), ``[stats]``, ``[params]`` (:class:`harness.pipeline.ExceptionsParams`).
Writes ``table4.csv``, ``clusters.csv``, ``config.json`` and ``env.json`` to
``out/name/`` (:func:`harness.pipeline.exceptions_experiment`), then
``report.md`` with the Table 4 rows (beside the thesis's for its models) and
their bar chart, and prints the rows.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from harness import census, plots
from harness.config import Config, register_experiment
from harness.pipeline import ExceptionsParams, exceptions_experiment
from harness.report import Report


@register_experiment("exceptions", ExceptionsParams)
def run(config: Config) -> Path:
    out = exceptions_experiment(config)
    table = pd.read_csv(out / "table4.csv")
    rep = Report(out, f"Table 4 statistics: {config.name}")
    rep.text(
        f"{', '.join(f'`{m}`' for m in config.models)}; {config.directions.count} "
        f"{config.directions.method} directions; VPA estimator `{config.vpa.estimator}`. "
        "Per (cluster, direction) pair Δx = (SUPA − VPA)/A; an exception when Δx > t + "
        f"{config.stats.eps:g}. “All nodes” counts every pair including single-face "
        "leaves, “internal” leaves them out. All columns: [table4.csv](table4.csv); per "
        "cluster: [clusters.csv](clusters.csv)."
    )
    if config.vpa.estimator == "none":
        rep.text('No rays traced (`[vpa] estimator = "none"`): no exception rates.')
        print(table.to_string(index=False))
        return rep.write()
    side = census.thesis_side_by_side(table, config.stats.thresholds, config.stats.min_faces)
    rep.table(side, "Table 4 rows (internal avg max = over clusters with an exception)")
    rep.figure(
        plots.plot_exception_rates(census.exception_rates(side, config.stats.thresholds)),
        "table4_bars",
        "Exception percentages per model and threshold.",
    )
    print(side.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    return rep.write()
