"""Config validation: unknown keys, types, and the error messages that name them."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from harness.config import config_from_dict, load_config, register_experiment
from harness.errors import HarnessError


@dataclass(frozen=True)
class _Params:
    level: int = 1


@register_experiment("_test_config", _Params)
def _run(config):
    return config.out_dir


def test_defaults_and_values():
    cfg = config_from_dict(
        {
            "experiment": "_test_config",
            "name": "x",
            "models": "procedural:disc",
            "directions": {"count": 100},
            "params": {"level": 3},
        }
    )
    assert cfg.models == ("procedural:disc",)
    assert cfg.directions.count == 100 and cfg.directions.method == "stratified"
    assert cfg.stats.thresholds == (0.0, 0.001, 0.01)
    assert cfg.params.level == 3
    assert cfg.to_dict()["params"] == {"level": 3}


@pytest.mark.parametrize(
    ("raw", "match"),
    [
        ({"experiment": "_test_config", "bogus": 1}, "unknown key 'bogus'.*valid keys"),
        (
            {"experiment": "_test_config", "vpa": {"estimatr": "x"}},
            r"\[vpa\].*'estimatr'.*estimator",
        ),
        (
            {"experiment": "_test_config", "directions": {"count": "many"}},
            "count must be an integer",
        ),
        ({"experiment": "_test_config", "stats": {"thresholds": 0.1}}, "thresholds must be a list"),
        ({"experiment": "_test_config", "params": {"lvl": 1}}, r"\[params\].*'lvl'.*level"),
        ({"experiment": "nope"}, "unknown experiment 'nope'"),
        ({}, "missing 'experiment'"),
    ],
)
def test_bad_configs_name_the_key(raw, match):
    with pytest.raises(HarnessError, match=match):
        config_from_dict(raw, "cfg.toml")


def test_load_config_errors(tmp_path):
    with pytest.raises(HarnessError, match="no such config file"):
        load_config(tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("experiment = \n")
    with pytest.raises(HarnessError, match="invalid TOML"):
        load_config(tmp_path / "bad.toml")
