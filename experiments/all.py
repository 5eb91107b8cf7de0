"""``experiment = "all"``: run a list of configs in order and write one index report.

The index (``<out>/index.md``) links every experiment's report, lists its
verdicts (from its ``verdicts.json``) and how long it took. Every listed config
runs with this config's ``out`` (so ``harness run configs/all.toml --out DIR``
writes everything under ``DIR``).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from tqdm.auto import tqdm

from harness.api import run as run_config
from harness.config import Config, load_config, register_experiment
from harness.io import atomic_write_text
from harness.report import markdown_table, read_verdicts, write_run_info
from harness.stages import bar_disable


@dataclass(frozen=True)
class AllParams:
    """``configs``: config files to run, in order (paths relative to the working directory)."""

    configs: tuple[str, ...] = ()


@register_experiment("all", AllParams)
def run(config: Config) -> Path:
    p: AllParams = config.params
    # validate all before running any; every report goes under this run's out folder
    configs = [dataclasses.replace(load_config(c), out=config.out) for c in p.configs]
    out = Path(config.out)
    write_run_info(config, config.out_dir)
    rows, sections = [], []
    t_all = time.perf_counter()
    for cfg in tqdm(configs, desc="all", unit="experiment", disable=bar_disable()):
        t0 = time.perf_counter()
        report = run_config(cfg)  # each experiment's folder staged and swapped in whole
        seconds = time.perf_counter() - t0
        v = read_verdicts(report.parent)
        rel = report.resolve().relative_to(out.resolve())
        rows.append(
            {
                "experiment": cfg.name,
                "report": f"[{rel}]({rel})",
                "claims": len(v["verdicts"]),
                "reproduced": sum(x[1].startswith("reproduced") for x in v["verdicts"]),
                "seconds": round(seconds, 1),
            }
        )
        lines = [f"## [{v['title']}]({rel})", ""]
        lines += [f"* {claim} — **{res}**" for claim, res in v["verdicts"]]
        sections.append("\n".join(lines))
    total = time.perf_counter() - t_all
    text = (
        "# Chapter 4 reproduction: index\n\n"
        f"{len(configs)} experiments in {total:.0f} s (wall clock).\n\n"
        + markdown_table(pd.DataFrame(rows))
        + "\n\n"
        + "\n\n".join(sections)
        + "\n"
    )
    path = out / "index.md"
    atomic_write_text(path, text)
    return path
