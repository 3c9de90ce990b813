"""The README and docs/ name only what exists: files, folders, links and their headings."""

from __future__ import annotations

import importlib.util
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
TOP = ("controller", "hal", "tests", "tools", "config", "docs", "systemd", ".ci")
SKIP = {".venv", "build", ".git", "__pycache__", "stewartd.egg-info"}
OUTSIDE = {"PAPER.md"}  # the method, restated and checked: kept beside the repository

# A repository path: starts at a top folder, not inside another path or a URL.
TOPS = "|".join(map(re.escape, TOP))
PATH = re.compile(rf"(?<![\w/.~$@:-])((?:{TOPS})/[\w.*/-]*[\w*/])")
# A file named alone (`cycle.py`): it must exist somewhere in the tree.
NAME = re.compile(r"(?<![\w/.~$-])([A-Za-z_][\w-]*\.(?:py|c|md))\b(?![\w/(-])")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^(```|~~~)")


def _files() -> set[str]:
    """Every file and folder name in the tree, the SKIP folders not walked (the venv's
    thousands of files were walked and dropped: 0.15 CPU-s of every worker's collection)."""
    names = set()
    for _, folders, files in os.walk(ROOT):
        folders[:] = [f for f in folders if f not in SKIP]
        names.update(folders)
        names.update(f for f in files if f not in SKIP)
    return names


FILES = _files()


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    found, fenced = set(), False
    for line in page.read_text().splitlines():
        if FENCE.match(line):
            fenced = not fenced
        elif not fenced and line.startswith("#"):
            found.add(_slug(line.lstrip("#")))
    return found


def _exists(relative: str) -> bool:
    if "*" in relative:
        return any(ROOT.glob(relative.rstrip("/")))
    return (ROOT / relative).exists()


def _named(page: Path) -> list[tuple[int, str]]:
    """(line, path) of every repository path the page names, links aside."""
    out = []
    for number, line in enumerate(page.read_text().splitlines(), 1):
        text = LINK.sub(" ", line)
        out += [(number, m.rstrip(".")) for m in PATH.findall(text)]
    return out


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_repository_path_a_page_names_exists(page: Path) -> None:
    missing = [f"line {n}: {p}" for n, p in _named(page) if not _exists(p)]
    assert not missing, "\n".join(missing)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_file_a_page_names_alone_exists_somewhere(page: Path) -> None:
    missing = []
    for number, line in enumerate(page.read_text().splitlines(), 1):
        for name in NAME.findall(LINK.sub(" ", PATH.sub(" ", line))):
            if name not in FILES and name not in OUTSIDE:
                missing.append(f"line {number}: {name}")
    assert not missing, "\n".join(missing)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_link_of_a_page_reaches_its_file_and_heading(page: Path) -> None:
    broken = []
    for number, line in enumerate(page.read_text().splitlines(), 1):
        for target in LINK.findall(line):
            if re.match(r"[a-z]+:", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            if not dest.exists():
                broken.append(f"line {number}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"line {number}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def _module_map():  # tools/ is no package: load the generator by its path
    spec = importlib.util.spec_from_file_location("module_map", ROOT / "tools" / "module_map.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_modules_md_lists_exactly_the_modules_there_are() -> None:
    tool = _module_map()
    listed = tool.listed((ROOT / "docs" / "modules.md").read_text())
    there = {str(p) for p in tool.modules()}
    assert sorted(there - listed) == [], "not listed: run tools/module_map.py"
    assert sorted(listed - there) == [], "listed but gone: run tools/module_map.py"


def test_the_checker_sees_a_missing_path_a_bare_name_and_a_dead_anchor(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text(
        "See `controller/law/mrac.py` and `hal/sim/` ([arch](docs/architecture.md#nowhere)).\n"
    )
    assert [p for _, p in _named(page)] == ["controller/law/mrac.py", "hal/sim/"]
    assert not _exists("controller/law/mrac.py") and _exists("hal/sim/")
    assert "mrac.py" not in FILES
    assert "nowhere" not in _anchors(ROOT / "docs" / "architecture.md")
