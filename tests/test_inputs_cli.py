"""Bad input through the CLI: exit 2, one stderr line without a traceback, outputs untouched.

Flags, config values (hypothesis-fuzzed, bounded and derandomised), output folders, config
files and scenes, and ``harness run``'s validation before writing; bad input *files*
(faces.csv, cache entries, mesh files) are in tests/test_inputs_files.py. Commands run
in-process through ``harness.cli.main``.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from cli_checks import (
    FUZZ,
    GOOD_FACES,
    TRI_OBJ,
    assert_clean_error,
    exceptions_args,
    write_tri_obj,
)
from hypothesis import given
from hypothesis import strategies as st

from harness.cli import main


@pytest.fixture
def cup(tmp_path):
    return write_tri_obj(tmp_path)


# ---- number flags and config numbers -------------------------------------------------


@pytest.mark.parametrize(
    "extra",
    [
        ["--seed", "-1"],
        ["--threads", "0"],
        ["--directions", "0"],
        ["--samples", "x"],
        ["--block", "0"],
        ["--thresholds", "-0.5"],
        ["--thresholds", "0.001,0.001"],
        ["--thresholds", "nan"],
    ],
)
def test_bad_exception_flags(capsys, tmp_path, cup, extra):
    assert_clean_error(capsys, exceptions_args(cup, tmp_path / "out", *extra), tmp_path)


@pytest.mark.parametrize(
    "argv",
    [
        ["reference", "SCENE", "--tol", "-1"],
        ["reference", "SCENE", "--seed", "-1"],
        ["solve", "SCENE", "--threads", "0"],
        ["solve", "SCENE", "--epsilon", "nan"],
        ["cluster", "MESH", "--fit", "-1"],
        ["cluster", "MESH", "--fit", "0", "--orientation", "0", "--shape", "0"],
    ],
)
def test_bad_number_flags_of_other_commands(capsys, tmp_path, cup, argv):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE)
    argv = [scene if a == "SCENE" else cup if a == "MESH" else a for a in argv]
    assert_clean_error(capsys, argv, tmp_path)


CONFIG = """experiment = "exceptions"
name = "bad"
models = ["{mesh}"]
out = "{out}"
[directions]
count = 16
[vpa]
threads = 1
{extra}
"""

BAD_CONFIG_VALUES = [
    "[stats]\neps = nan",
    "[stats]\neps = -1.0",
    "[stats]\nthresholds = [-0.5]",
    "[stats]\nthresholds = [0.0, 0.0]",
    "[hierarchy]\nfit = nan",
    "[hierarchy]\nfit = inf",
    "[hierarchy]\nfit = -1.0",
    "[hierarchy]\nfit = 0.0\norientation = 0.0\nshape = 0.0",
    "[vpa]\nseed = -1",
    "[stats]\nblock = 0",
]


def _run_config(tmp_path, cup, extra):
    text = CONFIG.format(mesh=cup, out=tmp_path / "results", extra=extra)
    # a second [vpa] table is invalid TOML, so merge it into the first
    if "[vpa]\nseed" in extra:
        text = text.replace("[vpa]\nthreads = 1\n[vpa]\n", "[vpa]\nthreads = 1\n")
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("extra", BAD_CONFIG_VALUES)
def test_bad_config_numbers(capsys, tmp_path, cup, extra):
    line = assert_clean_error(capsys, ["run", _run_config(tmp_path, cup, extra)], tmp_path)
    assert "bad.toml" in line


@FUZZ
@given(
    key=st.sampled_from(
        ["[stats]\neps", "[stats]\nthresholds", "[hierarchy]\nfit", "[hierarchy]\nshape"]
    ),
    value=st.one_of(
        st.floats(allow_nan=False, allow_infinity=True, max_value=-1e-300),
        st.sampled_from([float("nan"), float("inf"), float("-inf")]),
    ),
)
def test_fuzz_config_values(capsys, tmp_path, cup, key, value):
    text = repr(value)
    rhs = f"[{text}]" if key.endswith("thresholds") else text
    path = _run_config(tmp_path, cup, f"{key} = {rhs}")
    assert_clean_error(capsys, ["run", path], tmp_path)


# ---- output paths ---------------------------------------------------------------------


def test_out_under_a_regular_file_fails_before_computing(capsys, tmp_path, cup):
    (tmp_path / "file").write_text("x")
    assert_clean_error(capsys, exceptions_args(cup, tmp_path / "file" / "out"), tmp_path)
    assert_clean_error(
        capsys,
        exceptions_args(cup, tmp_path / "out", "--areas", tmp_path / "file" / "a.npz"),
        tmp_path,
    )


def test_out_folder_of_foreign_files_is_kept_aside(capsys, caplog, tmp_path, cup, monkeypatch):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    assert main([str(a) for a in exceptions_args(cup, tmp_path / "mine")]) == 0
    assert (tmp_path / "mine.old-1" / "notes.txt").read_text() == "keep me"
    assert not (tmp_path / "mine" / "notes.txt").exists()
    assert "moved to" in caplog.text
    monkeypatch.chdir(tmp_path)
    assert_clean_error(capsys, exceptions_args(cup, "."), tmp_path, "working folder")


def test_rerun_replaces_the_whole_folder_and_failures_leave_it(capsys, tmp_path, cup):
    out = tmp_path / "out"
    assert main([str(a) for a in exceptions_args(cup, out)]) == 0
    (out / "stale.csv").write_text("old")
    assert main([str(a) for a in exceptions_args(cup, out)]) == 0
    assert not (out / "stale.csv").exists()
    assert (out / "table4.csv").is_file() and (out / "clusters.csv").is_file()
    capsys.readouterr()
    assert_clean_error(capsys, exceptions_args(tmp_path / "missing.ply", out), tmp_path)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_outputs_honour_the_umask(tmp_path, cup):
    old = os.umask(0o022)
    try:
        assert main([str(a) for a in exceptions_args(cup, tmp_path / "out")]) == 0
    finally:
        os.umask(old)
    for p in (tmp_path / "out").iterdir():
        assert p.stat().st_mode & 0o777 == 0o644, p


def test_models_with_one_stem_get_distinct_names(tmp_path, cup):
    import pandas as pd

    (tmp_path / "b").mkdir()
    other = tmp_path / "b" / "cup.obj"
    other.write_text(TRI_OBJ.replace("v 0 0 1", "v 0 0 2"))
    areas = tmp_path / "areas.npz"
    argv = exceptions_args(cup, tmp_path / "out", "--areas", areas)
    argv.insert(2, str(other))
    assert main([str(a) for a in argv]) == 0
    table = pd.read_csv(tmp_path / "out" / "table4.csv")
    assert list(table["model"]) == ["cup", "cup-2"]
    assert (tmp_path / "areas_cup.npz").is_file() and (tmp_path / "areas_cup-2.npz").is_file()


# ---- config files and scenes -----------------------------------------------------------

SCENE = """[[object]]
name = "room"
mesh = "procedural:room"
reflectance = 0.5
emission = 0.0
[object.params]
subdivisions = 1
[[object]]
name = "light"
mesh = "procedural:ceiling_light"
reflectance = 0.0
emission = 1.0
[object.params]
subdivisions = 1
"""


def test_non_utf8_toml(capsys, tmp_path):
    p = tmp_path / "latin.toml"
    p.write_bytes(b'experiment = "exceptions"\nname = "caf\xe9"\n')
    assert_clean_error(capsys, ["run", p], tmp_path, "UTF-8")
    assert_clean_error(capsys, ["solve", p, "--out", tmp_path / "o"], tmp_path, "UTF-8")


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("subdivisions = 1\n[[object]]", 'subdivisions = 1\nsize = "big"\n[[object]]', "size"),
        (
            "emission = 1.0\n[object.params]\n",
            "emission = 1.0\n[object.params]\ncenter = [2.0]\n",
            "center",
        ),
        ("emission = 0.0\n", "emission = 0.0\nrotate_deg = [nan, 0.0, 0.0]\n", "rotate_deg"),
        ("emission = 1.0\n", "emission = 1e308\n", "emission"),
        ("subdivisions = 1\n[[object]]", "subdivisions = 0\n[[object]]", "subdivisions"),
        (
            "emission = 1.0\n[object.params]\n",
            "emission = 1.0\n[object.params]\nsize = [0.0, 1e-200]\n",
            "size",
        ),
    ],
)
def test_bad_scene_values(capsys, tmp_path, old, new, match):
    p = tmp_path / "s.toml"
    p.write_text(SCENE.replace(old, new, 1))
    line = assert_clean_error(capsys, ["solve", p, "--out", tmp_path / "o"], tmp_path, match)
    assert "s.toml" in line


def test_room_sides_as_one_string_is_one_side():
    from harness.radiosity.scene import room

    assert room(subdivisions=1, sides="floor").n_faces == 2


def test_config_name_cannot_leave_out(capsys, tmp_path, cup):
    p = tmp_path / "c.toml"
    p.write_text(f'experiment = "exceptions"\nname = "../escape"\nmodels = ["{cup}"]\n')
    assert_clean_error(capsys, ["run", p], tmp_path, "name")


def test_scene_object_names_give_distinct_files(tmp_path):
    from harness.radiosity.output import write_object_plys
    from harness.radiosity.scene import load_scene

    p = tmp_path / "s.toml"
    text = SCENE.replace('name = "room"', 'name = "a b"').replace('name = "light"', 'name = "a_b"')
    p.write_text(text)
    scene = load_scene(p)
    paths = write_object_plys(tmp_path / "plys", scene, np.zeros((scene.n_faces, 3), np.uint8))
    assert len(set(paths)) == 2
    assert all(q.parent == tmp_path / "plys" for q in paths)


# ---- harness run: validate before writing ------------------------------------------------

SOLVE_CONFIG = """experiment = "solve"
name = "s"
out = "{out}"
[params]
scene = "{scene}"
{extra}
"""


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        ('norm = "L7"', "norm"),
        ("max_iter = 0", "max_iter"),
        ("tol = -1.0", "tol"),
        ('reference = "{other}"', "rows"),
    ],
)
def test_run_solve_bad_settings_write_nothing(capsys, tmp_path, extra, match):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE)
    other = tmp_path / "other"
    other.mkdir()
    (other / "faces.csv").write_text(GOOD_FACES)
    cfg = tmp_path / "run.toml"
    extra = extra.format(other=other)
    cfg.write_text(SOLVE_CONFIG.format(out=tmp_path / "results", scene=scene, extra=extra))
    assert_clean_error(capsys, ["run", cfg], tmp_path, match)
    assert not (tmp_path / "results").exists()


def test_zero_area_emitter_is_named(capsys, tmp_path):
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    p = tmp_path / "s.toml"
    p.write_text(
        SCENE.split('[[object]]\nname = "light"')[0]
        + '[[object]]\nname = "lamp"\nmesh = "flat.obj"\nreflectance = 0.0\nemission = 1.0\n'
    )
    line = assert_clean_error(capsys, ["solve", p, "--out", tmp_path / "o"], tmp_path, "zero area")
    assert "flat.obj" in line and "s.toml" in line


def test_threshold_labels_round_trip_and_stay_distinct(tmp_path, cup):
    import pandas as pd

    from harness.stats import threshold_label

    for t in (0.0, 0.001, 0.0010000001, 1e-7, 0.1 + 0.2, 12.0, 1e300):
        assert float(threshold_label(t)) == t
    assert threshold_label(0.0) == "0" and threshold_label(0.001) == "0.001"
    out = tmp_path / "out"
    argv = exceptions_args(cup, out, "--thresholds", "0.001,0.0010000001")
    argv += ["--areas", out / "areas.npz"]  # inside --out: must survive the folder swap
    assert main([str(a) for a in argv]) == 0
    cols = pd.read_csv(out / "table4.csv").columns
    assert {"pct_gt_0.001", "pct_gt_0.0010000001"} <= set(cols)
    assert (out / "areas.npz").is_file()


def test_run_stages_the_whole_folder(tmp_path, cup):
    p = _run_config(tmp_path, cup, "")
    assert main(["run", str(p)]) == 0
    out = tmp_path / "results" / "bad"
    assert {"table4.csv", "config.json", "env.json"} <= {q.name for q in out.iterdir()}
    (out / "stale.txt").write_text("old")
    assert main(["run", str(p)]) == 0
    assert not (out / "stale.txt").exists() and (out / "table4.csv").is_file()
    assert sorted(q.name for q in (tmp_path / "results").iterdir()) == ["bad"]


def test_all_stages_every_child_experiment(tmp_path, cup):
    child = _run_config(tmp_path, cup, "")
    every = tmp_path / "every.toml"
    every.write_text(
        f'experiment = "all"\nname = "every"\nout = "{tmp_path / "results"}"\n'
        f'[params]\nconfigs = ["{child}"]\n'
    )
    assert main(["run", str(every)]) == 0
    out = tmp_path / "results" / "bad"
    (out / "stale.txt").write_text("old")  # a child's folder is swapped in whole, too
    assert main(["run", str(every)]) == 0
    assert not (out / "stale.txt").exists() and (out / "table4.csv").is_file()
    assert (tmp_path / "results" / "index.md").is_file()
    hidden = [q.name for q in (tmp_path / "results").iterdir() if q.name.startswith(".")]
    assert hidden == []  # no staging folder left behind
