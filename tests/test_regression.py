"""Regression: Table 4 exception statistics of small models stay at their stored references.

The references in ``tests/reference/*.json`` are written by
``experiments/update_reference.py`` with the real pipeline (never typed in).
The pipeline is deterministic, so the tolerance is one (cluster, direction)
pair on each percentage (room for a single pair flipping through float32 ray
rounding on another platform) and 1e-6 relative on the Δx maxima: any change
that moves an exception fails.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import real_model_path

from experiments.update_reference import CASES, measure, reference_path


@pytest.mark.parametrize(("spec", "directions"), CASES, ids=[c[0] for c in CASES])
def test_exception_rates_match_reference(spec, directions):
    if not spec.startswith("procedural:"):
        real_model_path(spec)
    ref = json.loads(reference_path(spec).read_text())
    assert ref["directions"] == directions
    got = measure(spec, directions)
    assert got["clusters"] == ref["clusters"] and got["faces"] == ref["faces"]
    one_pair = 100.0 / (ref["clusters"] * directions)
    for key in ("pct_gt_0", "pct_gt_0.001", "pct_gt_0.01", "pct_internal_gt_0"):
        np.testing.assert_allclose(got[key], ref[key], rtol=0, atol=1.01 * one_pair, err_msg=key)
    for key in ("avg_max_all", "max_ge16"):
        np.testing.assert_allclose(got[key], ref[key], rtol=1e-6, atol=1e-12, err_msg=key)
    assert ref["pct_gt_0"] >= ref["pct_gt_0.001"] >= ref["pct_gt_0.01"]
