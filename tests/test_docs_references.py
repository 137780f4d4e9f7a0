"""Citations cannot go stale: every docs page, design section, markdown link and module that
the code, the tests and the docs name exists.

A fresh clone has only what is in the repository, so a citation of a file kept elsewhere
(the design document lived outside it once) or of a section that was renumbered is a
dead end for the reader; these tests find them by reading the files, nothing is imported.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "rwp_twin"
DOCS = REPO / "docs"
DESIGN = DOCS / "design.md"


def _sources() -> list[Path]:
    """Every file whose text may cite a docs page: code, rig and parameter files, tests,
    the README, the docs and the bring-up guide."""
    found = [REPO / "README.md", REPO / "Makefile", REPO / "pyproject.toml"]
    for folder, patterns in (
        (PACKAGE, ("*.py", "*.toml")),
        (REPO / "tests", ("*.py",)),
        (DOCS, ("*.md",)),
        (REPO / "hardware", ("*.md", "*.toml")),
        (REPO / "examples", ("*.toml", "*.md")),
    ):
        for pattern in patterns:
            found += sorted(folder.rglob(pattern))
    return [path for path in found if "__pycache__" not in path.parts]


SOURCES = _sources()
_DOCS_PATH = re.compile(r"\bdocs/[\w./-]*?\.(?:md|png)\b")
_DESIGN_SECTION = re.compile(r"design\.md\)?,?\s*§\s*(\d+)(?:\s*[–-]\s*(\d+))?")
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_MOD = re.compile(r":mod:`~?([\w.]+)`")


def _rel(path: Path) -> str:
    return str(path.relative_to(REPO))


def test_the_sources_are_found():
    names = {_rel(path) for path in SOURCES}
    assert {"README.md", "rwp_twin/params.py", "docs/design.md", "tests/test_sizing.py"} <= names


def test_no_file_cites_the_design_document_outside_the_repository():
    old = "DESIGN" + ".md"  # spelt in two so that this file does not cite it
    hits = [
        f"{_rel(path)}:{number}"
        for path in SOURCES
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if old in line
    ]
    assert not hits, f"cite docs/design.md (in the repository) instead of {old}: {hits}"


def test_every_cited_docs_file_exists():
    missing = sorted(
        f"{_rel(path)}: {cited}"
        for path in SOURCES
        for cited in set(_DOCS_PATH.findall(path.read_text(encoding="utf-8")))
        if not (REPO / cited).is_file()
    )
    assert not missing, f"cited docs files that do not exist: {missing}"


_TEST_PATH = re.compile(r"\btests/(?:[a-z0-9_]+/)*[a-z0-9_]+\.py\b")  # not tests/FILE.py


def test_every_cited_test_file_exists():
    # The docs say which test keeps a rule true; a renamed test file leaves them pointing
    # at nothing.
    missing = sorted(
        f"{_rel(path)}: {cited}"
        for path in SOURCES
        for cited in set(_TEST_PATH.findall(path.read_text(encoding="utf-8")))
        if not (REPO / cited).is_file()
    )
    assert not missing, f"cited test files that do not exist: {missing}"


def _design_sections() -> set[int]:
    headings = re.findall(r"^## (\d+)\. ", DESIGN.read_text(encoding="utf-8"), re.MULTILINE)
    return {int(n) for n in headings}


def test_every_cited_design_section_is_a_heading():
    sections = _design_sections()
    assert sections == set(range(1, max(sections) + 1)), "docs/design.md: ## 1. … ## n."
    bad = []
    cited = 0
    for path in SOURCES:
        for match in _DESIGN_SECTION.finditer(path.read_text(encoding="utf-8")):
            first = int(match[1])
            last = int(match[2] or first)
            cited += 1
            if not set(range(first, last + 1)) <= sections:
                bad.append(f"{_rel(path)}: {match[0]!r}")
    assert cited >= 30, f"only {cited} citations of docs/design.md §n found: is the pattern right?"
    assert not bad, f"cited sections of docs/design.md that are not headings there: {bad}"


def _anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces to -."""
    text = re.sub(r"[`*]", "", heading.strip()).lower()
    return "".join(c for c in text if c.isalnum() or c in " -_").replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"^(```|    ).*$", "", page.read_text(encoding="utf-8"), flags=re.MULTILINE)
    return {_anchor(h) for h in re.findall(r"^#+ (.+)$", text, re.MULTILINE)}


MARKDOWN = [path for path in SOURCES if path.suffix == ".md"]


@pytest.mark.parametrize("page", MARKDOWN, ids=_rel)
def test_every_markdown_link_resolves(page):
    bad = []
    for target in _LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):  # https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        linked = (page.parent / file_part).resolve() if file_part else page
        if not linked.exists():
            bad.append(f"{target}: no such file")
        elif anchor and linked.suffix == ".md" and anchor not in _anchors(linked):
            bad.append(f"{target}: no heading with that anchor in {_rel(linked)}")
    assert not bad, f"{_rel(page)}: {bad}"


def _module_exists(dotted: str) -> bool:
    path = REPO.joinpath(*dotted.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _named_modules(path: Path) -> list[str]:
    """The modules a module's docstring names with ``:mod:``, as absolute dotted names."""
    docstring = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    package = ".".join(parts[:-1])  # an __init__'s package, or a module's own package
    named = []
    for name in _MOD.findall(docstring):
        if name.startswith("."):
            name = package + name
        named.append(name)
    return named


def test_docstrings_name_only_modules_that_exist():
    modules = sorted(PACKAGE.rglob("*.py"))
    named = {path: _named_modules(path) for path in modules}
    assert sum(map(len, named.values())) >= 40, "the :mod: pattern finds too little"
    missing = [
        f"{_rel(path)}: {name}"
        for path, names in named.items()
        for name in names
        if name.startswith("rwp_twin") and not _module_exists(name)
    ]
    assert not missing, f"docstrings name modules that do not exist: {missing}"


def test_every_package_face_names_its_modules():
    # A package's docstring that lists its modules ("Modules:" or one "- :mod:" line each)
    # lists them all, so that a newcomer reading it sees every room; a face that only
    # names its main modules in prose is not held to it.
    incomplete = []
    for init in sorted(PACKAGE.rglob("__init__.py")):
        docstring = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))) or ""
        if "Modules" not in docstring and "- :mod:" not in docstring:
            continue
        named = set(_named_modules(init))
        package = ".".join(init.parent.relative_to(REPO).parts)
        inside = {
            f"{package}.{p.stem}"
            for p in init.parent.glob("*.py")
            if p.name != "__init__.py" and not p.stem.startswith("_")
        }
        if not inside <= named:
            incomplete.append(f"{_rel(init)}: {sorted(inside - named)}")
    assert not incomplete, f"package docstrings whose module list is incomplete: {incomplete}"


def test_the_shipped_files_list_names_every_shipped_file():
    data = PACKAGE / "data"
    shipped = sorted(
        str(p.relative_to(data))
        for p in data.rglob("*")
        if p.is_file() and p.suffix != ".pyc" and p.name != "__init__.py"
    )
    assert len(shipped) >= 8, shipped
    page = (DOCS / "architecture.md").read_text(encoding="utf-8")
    section = page.split("## Shipped files", 1)[1].split("\n## ", 1)[0]
    missing = [name for name in shipped if f"`{name}`" not in section]
    assert not missing, f"docs/architecture.md, Shipped files, does not name {missing}"


def test_the_readme_is_an_entry_point_that_maps_every_docs_page():
    # Issue 20: at most 200 lines, one row per docs page, so that a new page is findable
    # from the front door and the reference stays in docs/.
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(readme.splitlines()) <= 200
    unmapped = [p.name for p in sorted(DOCS.glob("*.md")) if f"](docs/{p.name})" not in readme]
    assert not unmapped, f"README.md's map of docs/ lacks {unmapped}"
    packages = sorted(p.parent.name for p in PACKAGE.glob("*/__init__.py"))
    unlisted = [name for name in packages if f"rwp_twin/{name}/" not in readme]
    assert not unlisted, f"README.md's map of the code lacks {unlisted}"
