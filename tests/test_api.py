"""The Python front door (harness.api): the README's example, lazy exports, agreement with
the pipeline and the CLI, `harness run --out`."""

from __future__ import annotations

import doctest
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import harness
from harness.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cup():
    return harness.load("procedural:teacup")


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README has no ```python example"
    return blocks[0]


def test_readme_example_runs_as_written():
    """The README's Python example, as a doctest: every shown output must match."""
    parser = doctest.DocTestParser()
    test = parser.get_doctest(_readme_example(), {}, "README.md", "README.md", 0)
    assert test.examples
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    assert runner.failures == 0


def test_module_doctests():
    import harness.api

    result = doctest.testmod(harness.api, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_import_is_cheap_and_exports_resolve():
    code = (
        "import sys, harness; "
        "print([m for m in ('numpy', 'pandas', 'numba') if m in sys.modules], harness.__version__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("]")[0] == "["  # nothing heavy imported by `import harness`
    assert set(harness.__all__) - {"__version__"} == set(harness._EXPORTS)
    for name in harness._EXPORTS:
        assert getattr(harness, name) is not None
    assert set(harness._EXPORTS) <= set(dir(harness))
    with pytest.raises(AttributeError):
        _ = harness.no_such_name


def test_version_is_the_distribution_version():
    from importlib.metadata import version

    assert harness.__version__ == version("harness")


def test_tree_and_attributes_are_cached(cup):
    tree, attrs = cup.tree, cup.attributes
    assert cup.tree is tree and cup.attributes is attrs  # built once, then cached
    assert cup.tree.n_faces == cup.mesh.n_faces
    np.testing.assert_allclose(cup.attributes.A, cup.tree.range_sums(cup.mesh.areas))


def test_exception_rates_agree_with_the_area_arrays(cup):
    """The streamed (fused) statistics against Δx computed from the (C, D) arrays."""
    thr = (0.0, 0.01)
    ex = cup.exceptions(directions=64, thresholds=thr, eps=1e-12)
    a = cup.areas(64, estimators=["supa", "centroid"])
    A = cup.attributes.A[:, None]
    dx = np.where(A > 0, (a["supa"] - a["centroid"]) / np.where(A > 0, A, 1), 0.0)
    row = ex.table.iloc[0]
    for t in thr:
        assert row[f"pct_gt_{t:g}"] == pytest.approx(100 * np.mean(dx > t + 1e-12), abs=1e-12)
    assert (dx > 1e-12).any()  # the cup has exceptions, so the comparison means something
    np.testing.assert_array_equal(ex.clusters["dx_max"], dx.max(axis=1))
    assert list(ex.clusters["model"].unique()) == ["procedural:teacup"]


def test_areas_nest_and_tidy_matches_arrays(cup):
    a = cup.areas(16, estimators=["supa", "nupa", "upper_obb", "centroid"])
    assert all(v.shape == (cup.tree.n_nodes, 16) for v in a.values())
    scale = cup.attributes.A[:, None] * 1e-9 + 1e-15
    assert (a["supa"] <= a["nupa"] + scale).all() and (a["nupa"] <= a["upper_obb"] + scale).all()
    assert (a["centroid"] <= a["nupa"] + scale).all()  # visible ≤ unoccluded
    tidy = cup.areas(16, estimators=["supa", "nupa"], tidy=True)
    assert len(tidy) == 2 * cup.tree.n_nodes * 16
    wide = tidy.pivot_table(index=["cluster", "direction"], columns="estimator", values="area")
    np.testing.assert_array_equal(wide["nupa"].to_numpy().reshape(-1, 16), a["nupa"])


def test_bad_settings_are_one_line_errors(cup):
    with pytest.raises(harness.HarnessError, match="unknown setting 'nope'"):
        cup.exceptions(directions=16, nope=1)
    with pytest.raises(harness.HarnessError, match="estimator 'vpa': unknown"):
        cup.areas(16, estimators=["vpa"])
    with pytest.raises(harness.ModelNotFound, match="no_such_model_xyz: model not found"):
        harness.load("no_such_model_xyz")


def test_api_exceptions_match_the_cli(cup, tmp_path, capsys):
    ex = cup.exceptions(directions=16)
    assert (
        main(["exceptions", "procedural:teacup", "--directions", "16", "--out", str(tmp_path)]) == 0
    )
    cli = pd.read_csv(tmp_path / "table4.csv")
    cols = [c for c in cli.columns if c.startswith(("pct_", "avg_max", "max_ge"))]
    np.testing.assert_allclose(
        ex.table[cols].to_numpy(float), cli[cols].to_numpy(float), rtol=1e-12
    )


def test_save_hierarchy_round_trip(cup, tmp_path):
    from harness.tree import load_tree

    path = cup.save(tmp_path / "cup.npz")
    with np.load(path) as z:
        np.testing.assert_array_equal(z["A"], cup.attributes.A)
        assert z["frame"].shape == (cup.tree.n_nodes, 3, 3)
    np.testing.assert_array_equal(load_tree(path).order, cup.tree.order)
    with pytest.raises(harness.HarnessError, match=r"must be a \.npz file"):
        cup.save(tmp_path / "cup.txt")


def test_run_out_and_models_leave_the_environment_alone(tmp_path, monkeypatch):
    cfg = tmp_path / "h.toml"
    cfg.write_text('experiment = "hierarchy"\nname = "h"\nmodels = ["procedural:teacup"]\n')
    monkeypatch.delenv("HARNESS_MODEL_PATH", raising=False)
    before = dict(os.environ)
    models = str(tmp_path / "models")
    assert main(["run", str(cfg), "--out", str(tmp_path / "o"), "--models", models]) == 0
    assert dict(os.environ) == before
    assert (tmp_path / "o" / "h" / "hierarchy.csv").is_file()
    import json

    assert json.loads((tmp_path / "o" / "h" / "env.json").read_text())["model_path"] == models


def test_run_q_draws_no_progress_bar_even_on_a_terminal(tmp_path, monkeypatch):
    """``harness run -q`` silences the experiments' bars as ``exceptions/solve/reference -q``
    silence theirs; the same run without ``-q`` on a (fake) terminal draws one."""
    import io

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    cfg = tmp_path / "h.toml"
    cfg.write_text('experiment = "hierarchy"\nname = "h"\nmodels = ["procedural:teacup"]\n')

    def stderr_of(*flags: str) -> str:
        err = Terminal()
        monkeypatch.setattr(sys, "stderr", err)
        assert main(["run", str(cfg), "--out", str(tmp_path / "o"), *flags]) == 0
        monkeypatch.setattr(sys, "stderr", sys.__stderr__)
        return err.getvalue()

    assert "hierarchy: 100%" in stderr_of()
    assert "hierarchy:" not in stderr_of("-q")
    assert "hierarchy: 100%" in stderr_of()  # -q does not outlive its command


def test_compare_checks_the_face_lists(tmp_path):
    faces = pd.DataFrame(
        {
            "object": ["a", "a", "b"],
            "face": [0, 1, 0],
            "area": [1.0, 2.0, 1.0],
            "B_r": [1.0, 2.0, 3.0],
            "B_g": [1.0, 2.0, 3.0],
            "B_b": [1.0, 2.0, 3.0],
        }
    )
    same = harness.compare(faces, faces)
    assert same.result["L1"] == 0 and same.result["Linf"] == 0
    brighter = faces.assign(B_r=faces["B_r"] * 1.1, B_g=faces["B_g"] * 1.1, B_b=faces["B_b"] * 1.1)
    assert harness.compare(brighter, faces).result["L1"] == pytest.approx(0.1)
    with pytest.raises(harness.HarnessError, match="differ at row 2"):
        harness.compare(faces.assign(object=["a", "a", "c"]), faces)
    with pytest.raises(harness.HarnessError, match="have 2 and 3 rows"):
        harness.compare(faces.iloc[:2], faces)


def test_exceptions_run_prints_the_rows_and_writes_a_report(tmp_path, capsys):
    cfg = tmp_path / "d.toml"
    cfg.write_text(
        'experiment = "exceptions"\nname = "d"\nmodels = ["procedural:teacup"]\n'
        "[directions]\ncount = 16\n"
    )
    assert main(["run", str(cfg), "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    table = pd.read_csv(tmp_path / "d" / "table4.csv")
    assert f"{table['pct_gt_0'][0]:.4g}" in printed and "measured, all nodes" in printed
    report = (tmp_path / "d" / "report.md").read_text()
    assert "![" in report and (tmp_path / "d" / "table4_bars.png").is_file()
    assert sorted(p.name for p in (tmp_path / "d").glob("*.csv")) == ["clusters.csv", "table4.csv"]
