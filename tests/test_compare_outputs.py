"""experiments.compare_outputs: byte-identical trees, timing-only changes, result changes."""

from __future__ import annotations

import pandas as pd

from experiments.compare_outputs import compare_trees, differs, main


def _tree(root, seconds, value, extra=False):
    (root / "run").mkdir(parents=True)
    pd.DataFrame({"model": ["a", "b"], "pct": [0.1, value], "seconds": [1.0, seconds]}).to_csv(
        root / "run" / "table.csv", index=False
    )
    pd.DataFrame({"k": [1, 2]}).to_csv(root / "same.csv", index=False)
    if extra:
        pd.DataFrame({"k": [3]}).to_csv(root / "extra.csv", index=False)
    return root


def test_identical_and_timing_only_trees_pass(tmp_path):
    old = _tree(tmp_path / "old", 2.0, 0.25)
    assert not differs(compare_trees(old, _tree(tmp_path / "same", 2.0, 0.25)))
    f = compare_trees(old, _tree(tmp_path / "slow", 9.0, 0.25))
    assert set(f.loc[f["file"] == "run/table.csv", "status"]) == {"same but timing", "timing"}
    assert not differs(f)
    assert main([str(old), str(tmp_path / "slow")]) == 0


def test_a_changed_result_or_a_missing_file_fails(tmp_path):
    old = _tree(tmp_path / "old", 2.0, 0.25)
    f = compare_trees(old, _tree(tmp_path / "new", 2.0, 0.5, extra=True))
    row = f[(f["file"] == "run/table.csv") & (f["column"] == "pct")].iloc[0]
    assert (row["status"], row["n_differ"], row["max_abs"], row["max_rel"]) == (
        "differs",
        1,
        0.25,
        0.5,
    )
    assert f.loc[f["file"] == "extra.csv", "status"].tolist() == ["only new"]
    assert differs(f)
    assert main([str(old), str(tmp_path / "new"), "--out", str(tmp_path / "cmp.csv")]) == 1
    assert len(pd.read_csv(tmp_path / "cmp.csv")) == len(f)
