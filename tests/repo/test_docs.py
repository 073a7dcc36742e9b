"""The repository documents itself: every ``docs/....md section N`` the code cites exists in the repo."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CITATION = re.compile(r"docs/([\w.-]+\.md)(?: section (\d+)(?: step (\d+))?)?")


def _citations():
    for folder in ("src", "tests", "benchmarks"):
        for path in (ROOT / folder).rglob("*.py"):
            if path == Path(__file__).resolve():
                continue
            for match in CITATION.finditer(path.read_text(encoding="utf-8")):
                yield path, match


def test_every_cited_document_and_section_exists():
    seen = 0
    for path, match in _citations():
        doc = ROOT / "docs" / match.group(1)
        assert doc.is_file(), f"{path.name} cites {match.group(0)}, which is not in the repository"
        if match.group(2):
            text = doc.read_text(encoding="utf-8")
            assert re.search(rf"^## {match.group(2)}\. ", text, re.M), f"{path.name}: no section {match.group(2)}"
            if match.group(3):
                section = text.split(f"\n## {match.group(2)}. ", 1)[1].split("\n## ", 1)[0]
                assert re.search(rf"^{match.group(3)}\. \*\*", section, re.M), f"{path.name}: {match.group(0)}"
        seen += 1
    assert seen >= 15  # the code cites the model document throughout


def test_nothing_cites_a_file_outside_the_repository():
    for folder in ("src", "tests", "benchmarks", "docs"):
        for path in (ROOT / folder).rglob("*"):
            if path.suffix in (".py", ".md") and path != Path(__file__).resolve():
                assert "SPEC.md" not in path.read_text(encoding="utf-8"), f"{path} cites SPEC.md (not in the repo)"
    assert "SPEC.md" not in (ROOT / "README.md").read_text(encoding="utf-8")


def test_the_readme_is_a_short_doorway_whose_links_resolve():
    """The README stays short (about 300 lines at most) and every relative link in it names a file."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 300
    links = re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", readme)
    assert links and all((ROOT / link).is_file() for link in links), [x for x in links if not (ROOT / x).is_file()]
