"""bench_radiosity_versus: the solver's time over the gather's at the same overall L1."""

from __future__ import annotations

import numpy as np
import pandas as pd

from experiments.bench_radiosity_versus import gather_ratio


def test_gather_ratio_interpolates_in_log_log():
    """Gather time ∝ L1^-2 through two measured rows: at the geometric mean of their L1 the
    interpolated time is the geometric mean of their times; outside the measured range
    there is no ratio (no extrapolation)."""
    df = pd.DataFrame(
        {
            "method": ["gather", "gather", "solver", "solver", "solver"],
            "L1": [0.01, 0.005, np.sqrt(0.01 * 0.005), 0.004, 0.02],
            "cpu_seconds": [10.0, 40.0, 4.0, 1.0, 1.0],
        }
    )
    out = gather_ratio(df)
    np.testing.assert_allclose(out["gather_cpu_at_L1"].iloc[2], 20.0, rtol=1e-12)
    np.testing.assert_allclose(out["cpu_ratio_to_gather"].iloc[2], 0.2, rtol=1e-12)
    assert out["gather_cpu_at_L1"].iloc[[0, 1, 3, 4]].isna().all()
