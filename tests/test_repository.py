"""The repository's shape (issue 14 items 6 and 8), checked on the source text.

- no module of the package over about 600 lines (one idea per module);
- argparse only in the CLI package (`habjax/cli/`);
- docstrings and comments point inside the repository (the README's physics notes), not
  to files beside it (the seed document, PHYSICS.md, STYLE.md of the workspace).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "habjax"
MODULES = sorted(PACKAGE.rglob("*.py"))
MAX_LINES = 620  # "about 600"
OUTSIDE = re.compile(r"PHYSICS\.md|STYLE\.md|PERFORMANCE\.md|shared/seed|000_1c741bca")


def _rel(path: Path) -> str:
    return str(path.relative_to(PACKAGE.parent))


def test_the_package_has_modules() -> None:
    assert len(MODULES) > 50, "habjax/ was not found beside tests/"


@pytest.mark.parametrize("path", MODULES, ids=_rel)
def test_module_size(path: Path) -> None:
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_LINES, f"{_rel(path)} has {n} lines (at most about 600: split it by idea)"


def test_argparse_only_in_the_cli() -> None:
    offenders = [
        _rel(p)
        for p in MODULES
        if "cli" not in p.relative_to(PACKAGE).parts
        and re.search(r"^\s*(import argparse|from argparse import)", p.read_text("utf-8"), re.M)
    ]
    assert offenders == []


def test_references_stay_inside_the_repository() -> None:
    hits = [
        f"{_rel(p)}:{i}: {line.strip()}"
        for p in MODULES
        for i, line in enumerate(p.read_text("utf-8").splitlines(), 1)
        if OUTSIDE.search(line)
    ]
    assert hits == [], "point to the README's physics notes instead:\n" + "\n".join(hits)
