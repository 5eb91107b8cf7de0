"""Dependencies point one way: the library never imports the experiments (entry points)."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

from harness.config import ENTRY_POINT_GROUP, EXPERIMENTS, config_from_dict, register_experiment
from harness.errors import HarnessError

ROOT = Path(__file__).resolve().parents[1]


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif (
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
        ):
            names.add(node.args[0].value)
    return names


def test_library_never_imports_experiments():
    offenders = {
        str(p.relative_to(ROOT)): sorted(
            m for m in _imported_modules(p) if m.split(".")[0] == "experiments"
        )
        for p in (ROOT / "harness").rglob("*.py")
    }
    assert not {k: v for k, v in offenders.items() if v}


def test_experiments_do_not_import_each_other():
    """Experiment modules share only ``experiments.common`` (plumbing), never another runner."""
    for p in (ROOT / "experiments").glob("*.py"):
        mods = {m for m in _imported_modules(p) if m.split(".")[0] == "experiments"}
        assert mods <= {"experiments", "experiments.common"}, p.name


def test_root_distribution_packages_only_harness():
    """``pip install .`` ships ``harness`` and its subpackages only: the packages setuptools
    discovers from the root's ``[tool.setuptools.packages.find]`` (namespace discovery, as
    for a pyproject build) all sit under ``harness`` (the README names the fresh-venv check)."""
    from setuptools import find_namespace_packages

    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    include = cfg["tool"]["setuptools"]["packages"]["find"]["include"]
    found = find_namespace_packages(str(ROOT), include=include)
    assert "harness" in found and "harness.radiosity" in found
    assert all(p == "harness" or p.startswith("harness.") for p in found), found


def test_every_registered_runner_is_an_entry_point():
    """Each ``@register_experiment`` in experiments/ is declared, under its kind, in
    experiments/pyproject.toml, and the installed metadata resolves it to that runner."""
    declared = tomllib.loads((ROOT / "experiments" / "pyproject.toml").read_text())
    eps = declared["project"]["entry-points"][ENTRY_POINT_GROUP]
    found = {}
    for p in (ROOT / "experiments").glob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.FunctionDef):
                for d in node.decorator_list:
                    if getattr(getattr(d, "func", None), "id", "") == "register_experiment":
                        found[d.args[0].value] = f"experiments.{p.stem}:{node.name}"
    assert found == eps
    for kind, target in eps.items():
        params, run = EXPERIMENTS[kind]
        assert f"{run.__module__}:{run.__name__}" == target
        assert run.experiment_params is params


def test_unknown_kind_names_the_known_ones():
    with pytest.raises(HarnessError, match=r"unknown experiment 'nope' \(one of .*table4"):
        config_from_dict({"experiment": "nope", "name": "x"}, "x.toml")


def test_in_process_registration_wins_and_is_listed():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class P:
        k: int = 1

    @register_experiment("test_layering_kind", P)
    def run(config):
        return config.params.k

    try:
        assert "test_layering_kind" in EXPERIMENTS and "test_layering_kind" in list(EXPERIMENTS)
        raw = {"experiment": "test_layering_kind", "name": "x", "params": {"k": 3}}
        cfg = config_from_dict(raw)
        assert EXPERIMENTS[cfg.experiment][1](cfg) == 3
    finally:
        EXPERIMENTS.unregister("test_layering_kind")


def test_sweep_workers_find_installed_kinds_without_imports(tmp_path):
    """Worker processes resolve an installed kind by its entry point (no ``imports``)."""
    from harness.sweep import expand, run_sweep, sweep_from_dict

    raw = {
        "experiment": "hierarchy",
        "name": "layering",
        "out": str(tmp_path),
        "models": ["procedural:teacup"],
        "sweep": {"hierarchy.fit": [1.0, 2.0]},
    }
    sweep = sweep_from_dict(raw, "layering.toml")
    result = run_sweep(sweep, workers=2, imports=())
    assert (result.ok, result.failed) == (2, 0)
    for job in expand(sweep):
        assert (result.root / "jobs" / job.id / "hierarchy.csv").is_file()


def test_unknown_kind_without_installed_experiments_says_how_to_install(monkeypatch):
    monkeypatch.setattr(type(EXPERIMENTS), "_entry_points", lambda self: {})
    monkeypatch.setattr(EXPERIMENTS, "_registered", {})
    with pytest.raises(HarnessError, match=r"no harness.experiments entry points installed"):
        config_from_dict({"experiment": "table4", "name": "x"}, "x.toml")
