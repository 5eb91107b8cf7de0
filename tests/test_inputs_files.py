"""Bad input files through the CLI and the loaders: exit 2 or one error line, no traceback.

One test per input class of issue 13 for ``faces.csv`` of ``harness compare``, cache
entries and mesh files, and hypothesis fuzzing of mesh files (bounded, derandomised);
flags, configs and output folders are in tests/test_inputs_cli.py.
"""

from __future__ import annotations

import struct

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
from harness.errors import HarnessError
from harness.mesh import load_mesh

# ---- compare on bad faces.csv ----------------------------------------------------------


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


def test_unusable_cache_dir_is_a_warning_not_a_failure(tmp_path, monkeypatch):
    cup = write_tri_obj(tmp_path)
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
