"""Sweep files: parse and validate ``[sweep]`` and ``[plot]``, expand the cross product into
jobs named by the hash of their resolved config (see :mod:`harness.sweep`)."""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib
import itertools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.config import EXPERIMENTS, SECTIONS, build_section, config_from_dict, read_toml
from harness.errors import HarnessError

#: Top-level config keys that may be swept (sections and params use dotted keys).
TOP_LEVEL_SWEEPABLE = ("models",)


@dataclass(frozen=True)
class PlotSpec:
    """The ``[plot]`` table: ``y`` column(s) against swept key ``x``."""

    x: str
    y: tuple[str, ...]
    logx: bool = False
    logy: bool = False
    title: str = ""


@dataclass(frozen=True)
class Job:
    """One point of the cross product.

    Attributes
    ----------
    id : str
        Short hash of the resolved config.
    params : dict
        Swept key -> value of this job.
    config : dict
        The raw config (base with the swept values set), valid for
        :func:`harness.config.config_from_dict`.
    """

    id: str
    params: dict[str, Any]
    config: dict[str, Any]


@dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: base config, axes (swept key -> values) and plot spec."""

    name: str
    source: str
    experiment: str
    out: str
    base: dict[str, Any]
    axes: dict[str, list[Any]]
    plot: PlotSpec | None = None


def valid_sweep_keys(experiment: str) -> list[str]:
    """Every key a ``[sweep]`` table may hold for experiment kind ``experiment``."""
    keys = list(TOP_LEVEL_SWEEPABLE)
    for section, cls in SECTIONS.items():
        keys += [f"{section}.{f.name}" for f in dataclasses.fields(cls)]
    params_cls, _ = EXPERIMENTS[experiment]
    if dataclasses.is_dataclass(params_cls):
        keys += [f"params.{f.name}" for f in dataclasses.fields(params_cls)]
    return keys


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def sweep_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Sweep:
    """Validate a parsed sweep document (base config + ``[sweep]`` + ``[plot]``).

    Raises
    ------
    HarnessError
        For an invalid base config, a swept key that is not a config field
        (naming the valid ones), a swept value that is not a non-empty list,
        or a bad ``[plot]`` table.
    """
    raw = dict(raw)
    axes_raw = raw.pop("sweep", {})
    plot_raw = raw.pop("plot", None)
    if not isinstance(axes_raw, dict):
        raise HarnessError(f"{source}: [sweep] must be a table of lists")
    base_cfg = config_from_dict(raw, source)
    valid = valid_sweep_keys(base_cfg.experiment)
    axes = _flatten(axes_raw)
    for key, values in axes.items():
        if key not in valid:
            raise HarnessError(
                f"{source} [sweep]: unknown key {key!r} (valid keys: {', '.join(valid)})"
            )
        if not isinstance(values, list) or not values:
            raise HarnessError(
                f"{source} [sweep]: {key} must be a non-empty list of values, got {values!r}"
            )
    plot = None
    if plot_raw is not None:
        if not isinstance(plot_raw, dict):
            raise HarnessError(f"{source} [plot]: must be a table")
        plot_raw = dict(plot_raw)
        if isinstance(plot_raw.get("y"), str):
            plot_raw["y"] = [plot_raw["y"]]
        for required in ("x", "y"):
            if required not in plot_raw:
                raise HarnessError(f"{source} [plot]: missing {required!r}")
        plot = build_section(PlotSpec, plot_raw, f"{source} [plot]")
        if plot.x not in axes:
            raise HarnessError(
                f"{source} [plot]: x = {plot.x!r} is not a swept key "
                f"(swept: {', '.join(axes) or 'none'})"
            )
        if not plot.y:
            raise HarnessError(f"{source} [plot]: y must name at least one summary column")
    return Sweep(
        name=base_cfg.name,
        source=source,
        experiment=base_cfg.experiment,
        out=base_cfg.out,
        base=raw,
        axes=axes,
        plot=plot,
    )


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (see the module docstring)."""
    return sweep_from_dict(read_toml(path), str(path))


def registering_modules(plugins: Sequence[str] = ()) -> list[str]:
    """Import ``plugins`` (modules that register extra experiment kinds) and return them.

    The list is :func:`run_sweep`'s ``imports``: every worker imports them too.
    Installed kinds need no import: workers find them by entry point
    (:data:`harness.config.ENTRY_POINT_GROUP`).
    """
    for module in plugins:
        importlib.import_module(module)
    return list(plugins)


def job_id(config: Any) -> str:
    """12-hex-digit SHA-256 of a validated :class:`Config`, ignoring name, out and source."""
    ident = {k: v for k, v in config.to_dict().items() if k not in ("name", "out", "source")}
    text = json.dumps(ident, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _set_dotted(raw: dict[str, Any], key: str, value: Any) -> None:
    head, _, tail = key.partition(".")
    if not tail:
        raw[head] = copy.deepcopy(value)
        return
    section = raw.get(head)
    raw[head] = section = dict(section) if isinstance(section, dict) else {}
    section[tail] = copy.deepcopy(value)


def expand(sweep: Sweep) -> list[Job]:
    """The jobs of ``sweep`` in cross-product order, every config validated.

    Raises
    ------
    HarnessError
        If a job's config is invalid (the message names the job's values) or two
        jobs resolve to the same config.
    """
    keys = list(sweep.axes)
    jobs: list[Job] = []
    seen: dict[str, dict[str, Any]] = {}
    for combo in itertools.product(*(sweep.axes[k] for k in keys)):
        params = dict(zip(keys, combo, strict=True))
        raw = copy.deepcopy(sweep.base)
        for key, value in params.items():
            _set_dotted(raw, key, value)
        where = f"{sweep.source} [sweep job {json.dumps(params, default=str)}]"
        cfg = config_from_dict(raw, where)
        jid = job_id(cfg)
        if jid in seen:
            raise HarnessError(
                f"{sweep.source} [sweep]: jobs {json.dumps(seen[jid], default=str)} and "
                f"{json.dumps(params, default=str)} have the same config (repeated value?)"
            )
        seen[jid] = params
        jobs.append(Job(jid, params, raw))
    return jobs


def sweep_root(sweep: Sweep, out: str | Path | None = None) -> Path:
    """``<out>/<sweep name>`` as an absolute path (``out`` defaults to the config's)."""
    return (Path(out if out is not None else sweep.out) / sweep.name).resolve()
