"""TOML experiment configs validated into frozen dataclasses.

A config file has top-level keys ``experiment`` (which runner), ``name``,
``models`` and ``out``, and one table per section below. Every section is a
frozen dataclass; unknown keys are rejected with the list of valid ones, and
values are checked against the field's type. Experiment-specific options live
in ``[params]`` and are validated by the experiment's own dataclass
(:func:`register_experiment`).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import tomllib
import types
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import HarnessError


@dataclass(frozen=True)
class HierarchyConfig:
    """Weights of the three face clustering cost terms (docs/math.md §14)."""

    fit: float = 1.0
    orientation: float = 1.0
    shape: float = 1.0

    def __post_init__(self) -> None:
        weights = {"fit": self.fit, "orientation": self.orientation, "shape": self.shape}
        for key, w in weights.items():
            _require(key, w, math.isfinite(w) and w >= 0, "a finite number >= 0")
        if not any(weights.values()):
            raise HarnessError("fit, orientation, shape: all weights are 0 (no cost to cluster by)")


@dataclass(frozen=True)
class DirectionsConfig:
    """The direction set: ``count`` directions by ``method`` (stratified | fibonacci)."""

    count: int = 484
    method: str = "stratified"

    def __post_init__(self) -> None:
        _require("count", self.count, self.count >= 1, ">= 1")


@dataclass(frozen=True)
class VpaConfig:
    """VPA estimator: ``centroid`` (the thesis's), ``stratified`` with ``samples`` per face, or
    ``exact`` (analytic, :mod:`harness.exact`)."""

    estimator: str = "centroid"
    samples: int = 1
    seed: int = 0
    threads: int = 2

    def __post_init__(self) -> None:
        _require("samples", self.samples, self.samples >= 1, ">= 1")
        _require("seed", self.seed, 0 <= self.seed < 2**63, "in 0..2^63-1")
        _require("threads", self.threads, self.threads >= 1, ">= 1")


@dataclass(frozen=True)
class StatsConfig:
    """Table 4 statistics.

    ``thresholds`` are Δx thresholds; a pair counts as an exception at t when
    Δx > t + ``eps`` (``eps`` absorbs float rounding, so that a flat, fully
    visible cluster with SUPA = VPA exactly in real arithmetic is not counted).
    ``min_faces`` is the cluster size for the largest-maximum column.
    """

    thresholds: tuple[float, ...] = (0.0, 0.001, 0.01)
    eps: float = 1e-12
    min_faces: int = 16
    block: int = 32

    def __post_init__(self) -> None:
        t = tuple(self.thresholds)
        ok = all(isinstance(x, int | float) and math.isfinite(x) and x >= 0 for x in t)
        _require("thresholds", list(t), ok and len(t) > 0, "one or more finite numbers >= 0")
        _require("thresholds", list(t), len(set(t)) == len(t), "distinct values")
        _require("eps", self.eps, math.isfinite(self.eps) and self.eps >= 0, "a finite number >= 0")
        _require("min_faces", self.min_faces, self.min_faces >= 1, ">= 1")
        _require("block", self.block, self.block >= 1, ">= 1")


def _require(key: str, value: Any, ok: bool, what: str) -> None:
    """Raise the one-line error ``key must be WHAT, got VALUE`` unless ``ok``."""
    if not ok:
        raise HarnessError(f"{key} must be {what}, got {value!r}")


SECTIONS: dict[str, type] = {
    "hierarchy": HierarchyConfig,
    "directions": DirectionsConfig,
    "vpa": VpaConfig,
    "stats": StatsConfig,
}

#: Entry point group through which installed distributions declare experiment kinds:
#: ``kind = "module:run"``, where ``run`` carries :func:`register_experiment`.
ENTRY_POINT_GROUP = "harness.experiments"


class ExperimentRegistry(Mapping[str, tuple[type, Callable[..., Any]]]):
    """Experiment kinds → ``(params dataclass, run(config) -> Path)``.

    Kinds come from two places: :func:`register_experiment` in a module already
    imported (plugins, tests), and the :data:`ENTRY_POINT_GROUP` entry points of
    the installed distributions, whose module is imported on first use of its
    kind. So the library names no application package: the repository's
    ``experiments`` distribution declares its kinds in ``experiments/pyproject.toml``.
    """

    def __init__(self) -> None:
        self._registered: dict[str, tuple[type, Callable[..., Any]]] = {}

    def register(self, kind: str, params: type, run: Callable[..., Any]) -> None:
        """Register ``run`` for ``kind`` in this process (it shadows an entry point)."""
        self._registered[kind] = (params, run)

    def unregister(self, kind: str) -> None:
        """Forget an in-process registration (entry points stay)."""
        self._registered.pop(kind, None)

    def _entry_points(self) -> dict[str, importlib.metadata.EntryPoint]:
        eps = importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
        return {ep.name: ep for ep in eps}

    def __getitem__(self, kind: str) -> tuple[type, Callable[..., Any]]:
        if kind in self._registered:
            return self._registered[kind]
        ep = self._entry_points().get(kind)
        if ep is None:
            raise KeyError(kind)
        run = ep.load()  # importing the module registers its kinds
        if kind not in self._registered:
            params = getattr(run, "experiment_params", None)
            if params is None:
                raise HarnessError(
                    f"entry point {kind} = {ep.value!r} ({ENTRY_POINT_GROUP}): "
                    "not a function decorated with register_experiment"
                )
            self._registered[kind] = (params, run)
        return self._registered[kind]

    def __contains__(self, kind: object) -> bool:
        return kind in self._registered or kind in self._entry_points()

    def __iter__(self) -> Iterator[str]:
        return iter(sorted({*self._registered, *self._entry_points()}))

    def __len__(self) -> int:
        return len({*self._registered, *self._entry_points()})


EXPERIMENTS = ExperimentRegistry()


def register_experiment(kind: str, params: type) -> Callable[[Callable], Callable]:
    """Decorator: register ``run(config) -> Path`` for ``experiment = kind`` with its params."""

    def wrap(fn: Callable) -> Callable:
        fn.experiment_params = params  # type: ignore[attr-defined]  (read by entry points)
        EXPERIMENTS.register(kind, params, fn)
        return fn

    return wrap


@dataclass(frozen=True)
class Config:
    """A whole validated experiment config."""

    experiment: str
    name: str
    models: tuple[str, ...] = ()
    out: str = "results"
    hierarchy: HierarchyConfig = field(default_factory=HierarchyConfig)
    directions: DirectionsConfig = field(default_factory=DirectionsConfig)
    vpa: VpaConfig = field(default_factory=VpaConfig)
    stats: StatsConfig = field(default_factory=StatsConfig)
    params: Any = None
    source: str = ""
    #: Folder the run writes into instead of ``out/name`` (the CLI's staging folder,
    #: :func:`harness.io.output_folder`); not part of the saved config.
    staging: str = field(default="", compare=False, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-able), the resolved config saved with results."""
        out = dataclasses.asdict(self)
        out.pop("staging")
        return out

    @property
    def out_dir(self) -> Path:
        return Path(self.staging) if self.staging else Path(self.out) / self.name


TOP_LEVEL = ("experiment", "name", "models", "out", "params", *SECTIONS)


def _check_type(where: str, key: str, value: Any, tp: Any) -> Any:
    """Coerce/validate one value against a dataclass field annotation."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _check_type(where, key, value, args[0])
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise HarnessError(f"{where}: {key} must be a list, got {value!r}")
        (inner, *_) = typing.get_args(tp)
        return tuple(_check_type(where, key, v, inner) for v in value)
    scalar = _SCALARS.get(tp)
    if scalar is not None:
        ok, what = scalar
        if not ok(value):
            raise HarnessError(f"{where}: {key} must be {what}, got {value!r}")
        return float(value) if tp is float else value
    return value


_SCALARS: dict[type, tuple[Callable[[Any], bool], str]] = {
    float: (lambda v: isinstance(v, int | float) and not isinstance(v, bool), "a number"),
    int: (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    bool: (lambda v: isinstance(v, bool), "true or false"),
    str: (lambda v: isinstance(v, str), "a string"),
}
"""Scalar field types: the test a TOML value passes, and what the message asks for."""


def build_section(cls: type, values: dict[str, Any], where: str) -> Any:
    """Validate a TOML table into dataclass ``cls``; unknown keys name the valid ones."""
    if not isinstance(values, dict):
        raise HarnessError(f"{where}: must be a table")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise HarnessError(f"{where}: unknown key {unknown[0]!r} (valid keys: {', '.join(names)})")
    kwargs = {k: _check_type(where, k, v, hints[k]) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise HarnessError(f"{where}: {exc}") from None


def config_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Config:
    """Validate a parsed TOML document into a :class:`Config`."""
    unknown = sorted(set(raw) - set(TOP_LEVEL) - {"sweep", "plot"})
    if unknown:
        raise HarnessError(
            f"{source}: unknown key {unknown[0]!r} (valid keys: {', '.join(TOP_LEVEL)})"
        )
    kind = raw.get("experiment")
    if not isinstance(kind, str):
        raise HarnessError(f"{source}: missing 'experiment' (one of {', '.join(EXPERIMENTS)})")
    if kind not in EXPERIMENTS:
        known = sorted(EXPERIMENTS)
        hint = (
            f"one of {', '.join(known)}"
            if known
            else f"no {ENTRY_POINT_GROUP} entry points installed: `pip install ./experiments`"
        )
        raise HarnessError(f"{source}: unknown experiment {kind!r} ({hint})")
    params_cls, _ = EXPERIMENTS[kind]
    sections = {
        key: build_section(cls, raw.get(key, {}), f"{source} [{key}]")
        for key, cls in SECTIONS.items()
    }
    models = raw.get("models", [])
    if isinstance(models, str):
        models = [models]
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not _plain_name(name):
        raise HarnessError(
            f"{source}: name must be a plain folder name (no '/', '\\', '..' or control "
            f"characters), got {name!r}"
        )
    out = raw.get("out", "results")
    if not isinstance(out, str) or not out:
        raise HarnessError(f"{source}: out must be a folder path, got {out!r}")
    return Config(
        experiment=kind,
        name=name,
        models=_check_type(source, "models", models, tuple[str, ...]),
        out=out,
        params=build_section(params_cls, raw.get("params", {}), f"{source} [params]"),
        source=source,
        **sections,
    )


def _plain_name(name: str) -> bool:
    """A single, visible path component: no separators, not '.' or '..', no control chars."""
    return (
        bool(name.strip())
        and name not in (".", "..")
        and not any(c in name for c in "/\\\0")
        and name.isprintable()
    )


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML config file."""
    raw = read_toml(path)
    raw.pop("sweep", None)
    return config_from_dict(raw, str(path))


def read_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Parse a TOML file; a missing, unreadable or malformed file is a one-line HarnessError."""
    p = Path(path)
    if p.is_dir():
        raise HarnessError(f"{p}: is a folder, not a {what} file")
    if not p.is_file():
        raise HarnessError(f"{p}: no such {what} file")
    try:
        text = p.read_bytes().decode("utf-8-sig")  # a byte-order mark is not content
    except OSError as exc:
        raise HarnessError(f"{p}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise HarnessError(f"{p}: not UTF-8 text (byte {exc.start}); TOML must be UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise HarnessError(f"{p}: invalid TOML ({exc})") from None
