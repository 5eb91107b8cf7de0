"""Scaling plumbing: refined models, the stage profile, progress quiet off a terminal."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd

from harness.cli import main
from harness.procedural import midpoint_subdivide, teacup


def test_midpoint_subdivision_keeps_the_surface():
    from harness.mesh import from_arrays

    cup = teacup()
    v, f = midpoint_subdivide(cup.vertices, cup.faces)
    fine = from_arrays(v, f, normalise=False)
    assert fine.n_faces == 4 * cup.n_faces
    np.testing.assert_allclose(fine.areas.sum(), cup.areas.sum(), rtol=1e-12)
    # the children of face i are faces i + k·F and add up to its area normal
    kids = fine.area_normals.reshape(4, cup.n_faces, 3).sum(axis=0)
    np.testing.assert_allclose(kids, cup.area_normals, atol=1e-15)


def test_refined_ply_round_trip(tmp_path):
    from experiments.refine_model import main as refine
    from harness.mesh import load_mesh

    assert refine(["procedural:teacup", "--levels", "1", "--noise", "1e-3", "--out",
                   str(tmp_path)]) == 0  # fmt: skip
    (path,) = tmp_path.glob("*.ply")
    assert path.name == "teacup_4k.ply"
    mesh = load_mesh(path, normalise=False)
    cup = teacup()
    v, f = midpoint_subdivide(cup.vertices, cup.faces)
    np.testing.assert_array_equal(mesh.faces, f)
    moved = np.linalg.norm(mesh.vertices - v, axis=1)
    assert (moved[: len(cup.vertices)] == 0).all()  # only the new vertices are jittered
    assert 1e-4 < moved[len(cup.vertices) :].mean() < 1e-2


def test_profile_records_every_stage(tmp_path, capsys):
    prof = tmp_path / "prof.csv"
    out = tmp_path / "o"
    assert main(["exceptions", "procedural:teacup", "--directions", "36", "--out", str(out),
                 "--profile", str(prof)]) == 0  # fmt: skip
    rows = pd.read_csv(prof)
    stages = ["load", "hierarchy", "attributes", "rays_stats", "frame", "write"]
    assert rows["stage"].tolist() == stages
    assert (rows["wall_s"] > 0).all() and (rows["cpu_s"] >= 0).all()
    assert (rows["peak_rss_mb"] >= rows["rss_mb"] * 0.5).all()
    assert "it/s" not in capsys.readouterr().err  # no bars: stderr is not a terminal here


def test_exceptions_run_imports_only_what_it_needs(tmp_path):
    """A ``harness exceptions`` process (with its stage bars) imports none of the packages
    only other commands, notebooks or async code need: its start-up is part of its wall."""
    code = (
        "import sys; from harness.cli import main; "
        f"assert main(['exceptions', 'procedural:teacup', '--directions', '4', '--out', "
        f"{str(tmp_path / 'o')!r}]) == 0; "
        "print(sorted(m for m in ('asyncio', 'matplotlib', 'dask', 'distributed', 'trimesh', "
        "'tqdm.auto', 'IPython') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


_EXIT_PROBE = """
import atexit, sys, threading, time
from harness.cli import main

class Teardown:
    def __del__(self):
        print("interpreter teardown", flush=True)

probe = Teardown()  # a module global: freed only by the interpreter's teardown
atexit.register(lambda: print("exit handler", flush=True))
if sys.argv[1] == "thread":
    def late():
        time.sleep(0.3)
        print("thread done")

    threading.Thread(target=late).start()
sys.argv = ["harness", "--help"]
print("buffered line")  # (stdout is a pipe: block-buffered until flushed)
sys.exit(main())
"""


def test_cli_exit_skips_the_teardown_after_the_exit_handlers():
    """``harness`` ends its process with the command's exit code after the exit handlers and
    with its streams flushed, skipping the interpreter's teardown; with another thread still
    running it exits normally, after that thread."""
    run = [sys.executable, "-c", _EXIT_PROBE]
    fast = subprocess.run([*run, "main"], capture_output=True, text=True, timeout=120)
    assert fast.returncode == 0
    assert "buffered line" in fast.stdout and "usage: harness" in fast.stdout
    assert fast.stdout.rstrip().endswith("exit handler")
    assert "interpreter teardown" not in fast.stdout
    slow = subprocess.run([*run, "thread"], capture_output=True, text=True, timeout=120)
    assert slow.returncode == 0
    lines = slow.stdout.rstrip().splitlines()
    assert "usage: harness" in slow.stdout and "thread done" in lines
    assert lines.index("thread done") < lines.index("exit handler")
    assert "interpreter teardown" in lines


def test_cli_exit_code_is_the_commands():
    out = subprocess.run(
        [sys.executable, "-m", "harness.cli", "exceptions", "no/such/model.ply"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.startswith("harness: error:") and len(out.stderr.splitlines()) == 1


def test_freed_large_arrays_go_back_to_the_system():
    """With the mmap threshold fixed (as ``harness exceptions`` does), arrays allocated after
    a 16 MiB one was freed are mappings of their own: freeing them lowers the RSS again
    (by glibc's default the threshold rises to 16 MiB, the arrays come from the heap, and
    with small arrays between them the heap keeps them resident)."""
    import platform

    from harness.stages import map_large_arrays, rss_mb

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return
    assert map_large_arrays()
    big = np.ones(16 << 17)
    del big
    before = rss_mb()
    parts, pins = [], []
    for _ in range(64):  # 64 arrays of 1 MiB, each followed by a small one that stays
        parts.append(np.ones(1 << 17))
        pins.append(np.ones(64))
    assert rss_mb() > before + 48
    del parts
    assert rss_mb() < before + 16
