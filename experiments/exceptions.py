"""``experiment = "exceptions"``: Table 4 (SUPA vs VPA bounds exceptions) and the bound checks.

Config: ``models``, ``[directions]``, ``[vpa]`` (``estimator = "none"`` traces
no rays), ``[stats]``, ``[params]`` (:class:`harness.pipeline.ExceptionsParams`).
Writes ``table4.csv``, ``clusters.csv``, ``config.json`` and ``env.json`` to
``out/name/``.
"""

from __future__ import annotations

from pathlib import Path

from harness.config import Config, register_experiment
from harness.pipeline import ExceptionsParams, exceptions_experiment


@register_experiment("exceptions", ExceptionsParams)
def run(config: Config) -> Path:
    return exceptions_experiment(config)
