"""The repository's docs: every `docs/math.md §N` the code cites exists, as do named docs."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sections() -> set[int]:
    text = (ROOT / "docs" / "math.md").read_text()
    return {int(n) for n in re.findall(r"^## §(\d+) ", text, re.M)}


def test_math_sections_are_numbered_in_order():
    assert sorted(_sections()) == list(range(1, 15))


def test_every_citation_names_an_existing_section():
    have = _sections()
    cited: dict[str, set[int]] = {}
    sources = [*ROOT.glob("harness/**/*.py"), *ROOT.glob("experiments/*.py")]
    sources += [*ROOT.glob("tests/*.py"), *ROOT.glob("configs/**/*.toml"), ROOT / "README.md"]
    for path in sources:
        for line in path.read_text().splitlines():
            if "docs/math.md" in line:
                tail = line.split("docs/math.md", 1)[1]
                for a, b in re.findall(r"§(\d+)(?:[–-](\d+))?", tail):
                    nums = range(int(a), int(b or a) + 1)
                    cited.setdefault(str(path.relative_to(ROOT)), set()).update(nums)
    assert len(cited) >= 10  # the library cites it throughout
    missing = {p: sorted(n - have) for p, n in cited.items() if n - have}
    assert not missing
    assert not [p for p in ROOT.glob("harness/**/*.py") if "chapter4-math" in p.read_text()]


def test_docs_named_in_the_readme_exist():
    readme = (ROOT / "README.md").read_text()
    for name in re.findall(r"`(docs/[\w./-]+\.(?:md|py))`", readme):
        assert (ROOT / name).is_file(), name


def test_readme_layout_names_every_module():
    """The README's Layout lists the tree as it is: every module of ``harness/`` by its file
    name, every subpackage by its folder."""
    readme = (ROOT / "README.md").read_text()
    layout = readme[readme.index("## Layout") : readme.index("## Quick start")]
    missing = []
    for p in sorted((ROOT / "harness").rglob("*.py")):
        rel = p.relative_to(ROOT / "harness")
        if rel.parent != Path(".") and f"{rel.parent.as_posix()}/" not in layout:
            missing.append(f"{rel.parent.as_posix()}/")
        if rel.name != "__init__.py" or rel.parent == Path("."):
            if not re.search(rf"(?<![\w.]){re.escape(rel.name)}\b", layout):
                missing.append(rel.as_posix())
    assert not missing, f"README Layout does not name {sorted(set(missing))}"
