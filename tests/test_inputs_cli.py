"""Bad input through the CLI: exit 2, one stderr line without a traceback, outputs untouched.

One test per input class of issue 13, and hypothesis fuzzing of mesh files and config
values (bounded, derandomised). Commands run in-process through ``harness.cli.main``.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.cli import main
from harness.errors import HarnessError
from harness.mesh import load_mesh

FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` with its bytes (hidden ones too)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def assert_clean_error(capsys, argv, folder: Path, match: str | None = None) -> str:
    """Run ``harness argv``: exit 2, one stderr line, no traceback, ``folder`` unchanged."""
    before = snapshot(folder)
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("WARNING")]
    assert rc == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    if match:
        assert match in lines[0], lines[0]
    assert snapshot(folder) == before
    return lines[0]


TRI_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


@pytest.fixture
def cup(tmp_path):
    p = tmp_path / "cup.obj"
    p.write_text(TRI_OBJ)
    return p


def exceptions_args(mesh, out, *extra):
    return ["exceptions", mesh, "--directions", "16", "--threads", "1", "--out", out, *extra]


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


# ---- compare on bad faces.csv ----------------------------------------------------------

GOOD_FACES = "object,face,area,B_r,B_g,B_b\nroom,0,1.0,0.5,0.5,0.5\nroom,1,1.0,0.25,0.5,0.5\n"


@pytest.mark.parametrize(
    "content",
    [
        b"",
        b"\x00\x01\x02\xff\xfe binary",
        b"object,face,area,B_r,B_g,B_b\n",
        b"object,face,area,B_r,B_g,B_b\nroom,0,1.0,abc,0.5,0.5\nroom,1,1.0,1,1,1\n",
        b"object,face,area,B_r,B_g,B_b\nroom,0,1.0,nan,0.5,0.5\nroom,1,1.0,1,1,1\n",
        b"object,face,area,B_r,B_g,B_b\nroom,0,1.0,0,0,0\nroom,1,1.0,0,0,0\n",
        b"just,some\n1,2\n",
    ],
)
def test_compare_bad_faces_csv(capsys, tmp_path, content):
    (tmp_path / "sol").mkdir()
    (tmp_path / "ref").mkdir()
    (tmp_path / "sol" / "faces.csv").write_text(GOOD_FACES)
    (tmp_path / "ref" / "faces.csv").write_bytes(content)
    assert_clean_error(capsys, ["compare", tmp_path / "sol", tmp_path / "ref"], tmp_path)


def test_compare_accepts_files_and_an_out_folder(capsys, tmp_path):
    import json

    for d in ("sol", "ref"):
        (tmp_path / d).mkdir()
        (tmp_path / d / "faces.csv").write_text(GOOD_FACES.replace("0.25", "0.3"))
    (tmp_path / "ref" / "faces.csv").write_text(GOOD_FACES.replace(",0.5\n", ",0.0\n"))
    sol, ref = tmp_path / "sol" / "faces.csv", tmp_path / "ref" / "faces.csv"
    assert main(["compare", str(sol), str(ref)]) == 0
    assert (tmp_path / "sol" / "compare.csv").is_file()
    (tmp_path / "cmp").mkdir()
    assert main(["compare", str(sol), str(ref), "--out", str(tmp_path / "cmp")]) == 0
    result = json.loads((tmp_path / "cmp" / "compare.json").read_text())  # valid JSON
    assert result["L1_b"] is None and result["L1_r"] is not None  # blue is 0 in the reference


# ---- cache ----------------------------------------------------------------------------


def test_truncated_cache_entry_is_rebuilt_with_a_warning(tmp_path, caplog):
    from harness import procedural
    from harness.hierarchy import cached_hierarchy

    mesh = procedural.grid(4, 4, bumps=0.01)
    tree, hit = cached_hierarchy(mesh, cache_dir=tmp_path)
    assert not hit
    (entry,) = (tmp_path / "hierarchy").glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:50])
    again, hit = cached_hierarchy(mesh, cache_dir=tmp_path)
    assert not hit and "rebuilding" in caplog.text
    np.testing.assert_array_equal(again.parent, tree.parent)
    assert cached_hierarchy(mesh, cache_dir=tmp_path)[1]  # the rebuilt entry is good


def test_unusable_cache_dir_is_a_warning_not_a_failure(tmp_path, monkeypatch, cup):
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("HARNESS_CACHE_DIR", str(tmp_path / "file" / "cache"))
    assert main([str(a) for a in exceptions_args(cup, tmp_path / "out")]) == 0


# ---- mesh files ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("bin.obj", b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nend_header\n", "PLY"),
        ("empty.off", b"", "empty"),
        ("blank.off", b"\n\n  \n", "empty"),
        (
            "noface.ply",
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 0\n"
            b"property list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n",
            "no faces",
        ),
        ("trunc.stl", b"\0" * 80 + struct.pack("<I", 10) + b"\0" * 100, "STL"),
        ("flat.obj", b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "zero area"),
        ("zero.obj", b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", "zero-size"),
        ("idx0.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "index 0"),
        ("v2.off", b"OFF\n3 1 0\n0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "3 coordinates"),
    ],
)
def test_bad_mesh_files_name_the_problem(capsys, tmp_path, name, content, match):
    p = tmp_path / name
    p.write_bytes(content)
    assert_clean_error(capsys, exceptions_args(p, tmp_path / "out"), tmp_path, match)


def test_directory_as_mesh(capsys, tmp_path):
    (tmp_path / "m.ply").mkdir()
    assert_clean_error(capsys, ["info", tmp_path / "m.ply"], tmp_path, "folder")


SEEDS = {
    ".obj": TRI_OBJ.encode(),
    ".off": b"OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 3\n",
    ".ply": b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
    b"property float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n"
    b"0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n3 0 2 3\n3 1 2 3\n",
    ".stl": b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
    b"vertex 0 1 0\nendloop\nendfacet\nendsolid t\n",
    ".stl_binary": b"\0" * 80
    + struct.pack("<I", 2)
    + struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0)
    + struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0),
}


@FUZZ
@given(
    suffix=st.sampled_from(sorted(SEEDS)),
    edits=st.lists(
        st.tuples(st.integers(0, 400), st.integers(0, 3), st.binary(max_size=4)), max_size=4
    ),
)
def test_fuzz_mesh_files_load_or_fail_cleanly(tmp_path, suffix, edits):
    """Random byte edits (replace, insert, delete, truncate) of small valid files: the
    loader returns a finite normalised mesh or raises one HarnessError line."""
    data = bytearray(SEEDS[suffix])
    for pos, op, blob in edits:
        pos = min(pos, len(data))
        if op == 0:
            data[pos : pos + len(blob)] = blob
        elif op == 1:
            data[pos:pos] = blob
        elif op == 2:
            del data[pos : pos + 1 + len(blob)]
        else:
            del data[pos:]
    p = tmp_path / f"fuzz{suffix.removesuffix('_binary')}"
    p.write_bytes(bytes(data))
    try:
        mesh = load_mesh(p)
    except HarnessError as exc:
        assert "\n" not in str(exc)
        assert str(exc).startswith(str(p))
    else:
        assert np.isfinite(mesh.vertices).all()
        assert np.abs(mesh.vertices).max() <= 0.5 + 1e-12
        assert (mesh.areas > 0).any()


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
