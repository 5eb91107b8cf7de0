"""Shared checks of the bad-input tests (tests/test_inputs_cli.py, test_inputs_files.py).

``assert_clean_error`` runs a command in-process through ``harness.cli.main`` and checks
the contract for bad input: exit 2, one stderr line without a traceback, outputs untouched.
"""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, settings

from harness.cli import main

#: Hypothesis settings of the fuzz tests: bounded and derandomised.
FUZZ = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

#: A closed tetrahedron as OBJ text.
TRI_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"

#: A valid ``faces.csv`` of ``harness solve`` (two faces of one object).
GOOD_FACES = "object,face,area,B_r,B_g,B_b\nroom,0,1.0,0.5,0.5,0.5\nroom,1,1.0,0.25,0.5,0.5\n"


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


def write_tri_obj(folder: Path) -> Path:
    """:data:`TRI_OBJ` written to ``folder/cup.obj``."""
    p = folder / "cup.obj"
    p.write_text(TRI_OBJ)
    return p


def exceptions_args(mesh, out, *extra) -> list:
    """``harness exceptions`` of ``mesh`` into ``out``: 16 directions, one thread."""
    return ["exceptions", mesh, "--directions", "16", "--threads", "1", "--out", out, *extra]
