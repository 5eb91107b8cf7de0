"""Build the API reference (``docs/api/``) from the docstrings with pdoc; fail on any warning.

``make docs`` runs it, and so does ``make test``: the pages are generated output
(git-ignored), so there is no copy to go stale; what CI checks is that every
module of ``harness`` imports and renders without a warning (bad cross-reference,
unparsable annotation or docstring) and has a module docstring.

    python docs/build_api.py [OUT_DIR]     # default docs/api
"""

from __future__ import annotations

import pkgutil
import sys
import warnings
from pathlib import Path

import pdoc
import pdoc.render

import harness


def modules() -> list[str]:
    """``harness`` and its direct submodules (pdoc adds the modules of subpackages)."""
    found = pkgutil.iter_modules(harness.__path__, prefix="harness.")
    return ["harness", *sorted(m.name for m in found)]


def main(argv: list[str]) -> int:
    out = Path(argv[0]) if argv else Path(__file__).parent / "api"
    names = modules()
    pdoc.render.configure(docformat="numpy", footer_text=f"harness {harness.__version__}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*names, output_directory=out)
    problems = [f"{w.filename}:{w.lineno}: {w.message}" for w in caught]
    documented = sorted(n for n in sys.modules if n == "harness" or n.startswith("harness."))
    for name in documented:
        if not (sys.modules[name].__doc__ or "").strip():
            problems.append(f"{name}: no module docstring")
    for line in problems:
        print(f"docs: {line}", file=sys.stderr)
    if problems:
        return 1
    print(f"docs: {len(documented)} modules -> {out}/index.html")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
