"""Write the regression references ``tests/reference/*.json`` with the real pipeline.

Run after an intended change of the exception statistics:

    HARNESS_MODEL_PATH=/work/shared/models .venv/bin/python -m experiments.update_reference

Each reference holds the settings and the Table 4 percentages that
:func:`harness.pipeline.run_exceptions` gives for one model;
``tests/test_regression.py`` recomputes them with the same settings.
"""

from __future__ import annotations

import sys
from pathlib import Path

from harness.config import config_from_dict
from harness.io import atomic_write_json
from harness.models import find_model, resolve_model
from harness.pipeline import run_exceptions

REFERENCE = Path(__file__).resolve().parents[1] / "tests" / "reference"
#: Models, direction count; kept small so the regression test stays fast.
CASES = (("procedural:teacup", 100), ("procedural:crinkled", 100), ("teacup_newell_1040", 100))
KEYS = (
    "pct_gt_0",
    "pct_gt_0.001",
    "pct_gt_0.01",
    "pct_internal_gt_0",
    "avg_max_all",
    "max_ge16",
    "clusters",
    "faces",
)


def settings(directions: int) -> dict:
    """The config dict the references and the test both use."""
    return {
        "experiment": "exceptions",
        "name": "regression",
        "directions": {"count": directions, "method": "stratified"},
        "vpa": {"estimator": "centroid", "threads": 1},
    }


def measure(spec: str, directions: int) -> dict:
    """The reference numbers of one model."""
    cfg = config_from_dict(settings(directions))
    summary, _, _ = run_exceptions(resolve_model(spec), cfg, progress=False)
    return {k: summary[k] for k in KEYS}


def reference_path(spec: str) -> Path:
    return REFERENCE / f"{spec.replace(':', '_')}.json"


def main() -> int:
    for spec, n in CASES:
        if not spec.startswith("procedural:") and find_model(spec) is None:
            print(f"{spec}: not on the model search path, reference left unchanged")
            continue
        values = measure(spec, n)
        atomic_write_json(reference_path(spec), {"model": spec, "directions": n, **values})
        print(f"{spec}: {values}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
