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


def test_gather_ratio_per_object_uses_that_objects_l1():
    """Each object's ratio interpolates the gather's rows by that object's own L1 (the
    overall ratio unchanged by the object columns); an object the gather never errs on
    (L1 0, an emitter) gets no columns."""
    df = pd.DataFrame(
        {
            "method": ["gather", "gather", "solver"],
            "L1": [0.01, 0.005, np.sqrt(0.01 * 0.005)],
            "L1_statue": [0.08, 0.02, 0.04],
            "L1_statue_q1": [0.1, 0.05, 0.07],
            "L1_light": [0.0, 0.0, 0.0],
            "cpu_seconds": [10.0, 40.0, 4.0],
        }
    )
    out = gather_ratio(df)
    np.testing.assert_allclose(out["cpu_ratio_to_gather"].iloc[2], 0.2, rtol=1e-12)
    np.testing.assert_allclose(out["gather_cpu_at_L1_statue"].iloc[2], 20.0, rtol=1e-12)
    np.testing.assert_allclose(out["cpu_ratio_to_gather_statue"].iloc[2], 0.2, rtol=1e-12)
    assert "cpu_ratio_to_gather_light" not in out and "cpu_ratio_to_gather_statue_q1" not in out


def test_rescore_scores_saved_solutions_against_another_reference(tmp_path):
    """``--rescore``: the saved rows' errors are recomputed against the new reference (each
    equal to :func:`score` of the saved ``B``), their times kept, and the ratio redone."""
    from pathlib import Path

    from experiments.bench_radiosity_versus import rescore, score
    from harness.radiosity.output import write_faces_csv
    from harness.radiosity.scene import load_scene

    path = str(Path(__file__).parents[1] / "configs" / "scenes" / "cornell.toml")
    scene = load_scene(path)
    rng = np.random.default_rng(3)
    B_ref = rng.uniform(0.5, 1.5, (scene.n_faces, 3))
    ref = tmp_path / "ref"
    ref.mkdir()
    write_faces_csv(ref / "faces.csv", scene, B_ref, np.full_like(B_ref, 0.01))
    pd.DataFrame([{"seconds": 1.0, "rays": 1, "rays_per_face": 1}]).to_csv(
        ref / "reference.csv", index=False
    )
    src = tmp_path / "run"
    (src / "solutions").mkdir(parents=True)
    spread = [0.2, 0.05, 0.1]
    for i, s in enumerate(spread):
        np.save(
            src / "solutions" / f"{i:02d}.npy", B_ref * (1 + s * rng.standard_normal(B_ref.shape))
        )
    pd.DataFrame(
        {
            "method": ["gather", "gather", "solver"],
            "setting": ["a", "b", "c"],
            "cpu_seconds": [1.0, 16.0, 2.0],
            "L1": [9.0, 9.0, 9.0],
            "solution": ["00.npy", "01.npy", "02.npy"],
        }
    ).to_csv(src / "versus.csv", index=False)
    out = rescore(src, path, ref, tmp_path / "out")
    for i in range(3):
        want = score(scene, np.load(src / "solutions" / f"{i:02d}.npy"), B_ref)
        assert out.loc[i, "L1"] == want["L1"] != 9.0
        assert out.loc[i, "L1_sphere"] == want["L1_sphere"]
    np.testing.assert_array_equal(out["cpu_seconds"], [1.0, 16.0, 2.0])
    assert out.loc[0, "L1"] > out.loc[2, "L1"] > out.loc[1, "L1"]
    assert 1.0 < out.loc[2, "gather_cpu_at_L1"] < 16.0
    assert (tmp_path / "out" / "versus.csv").is_file()
