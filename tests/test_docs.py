"""The design doc is in the project, and every "docs/design.md §n" cited in code and docs exists there."""

from __future__ import annotations

import re

from conftest import REPO


def test_every_design_section_cited_exists():
    sections = set(re.findall(r"^## (\d+)\. ", (REPO / "docs" / "design.md").read_text(), flags=re.M))
    assert sections >= {str(n) for n in range(1, 12)}
    cited = {}
    for pattern in ("vict/**/*.py", "scripts/*.py", "rules/*.smk", "bench/*.py", "tests/*.py", "config/**/*.yaml",
                    "*.md", "docs/*.md", "data/*.md", "Snakefile"):
        for path in REPO.glob(pattern):
            for n in re.findall(r"docs/design\.md §(\d+)", path.read_text()):
                cited.setdefault(n, path.relative_to(REPO))
    assert cited, "nothing cites the design doc"
    missing = {n: str(p) for n, p in cited.items() if n not in sections}
    assert not missing, f"sections cited but absent from docs/design.md: {missing}"


def test_nothing_sends_a_reader_to_a_design_outside_the_project():
    for pattern in ("vict/**/*.py", "scripts/*.py", "rules/*.smk", "*.md", "docs/*.md", "data/*.md", "Snakefile"):
        for path in REPO.glob(pattern):
            text = path.read_text()
            assert "shared/DESIGN" not in text and not re.search(r"\bDESIGN §", text), path
