"""Shared fixtures: the model search path for real models."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from harness.models import find_model

# Tests read real models from HARNESS_MODEL_PATH; beside a checkout, ../shared/models is used.
_shared = Path(__file__).resolve().parents[2] / "shared" / "models"
if "HARNESS_MODEL_PATH" not in os.environ and _shared.is_dir():
    os.environ["HARNESS_MODEL_PATH"] = str(_shared)


def real_model_path(name: str) -> Path:
    """Path of a real model on the search path, or skip the test."""
    path = find_model(name)
    if path is None:
        pytest.skip(f"real model {name} not on HARNESS_MODEL_PATH")
    return path


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep stage caches out of the work tree during tests."""
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cache"))
