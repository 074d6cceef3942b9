"""The README stays one page that leads into the documentation, and its links hold.

The site itself is built with ``mkdocs build --strict`` in ``.ci/run`` (links between
pages, anchors, the nav, the generated reference tables); these checks cover what the
site build does not see: the README, which lives outside ``docs/pages``.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MAX_README_LINES = 200
FENCE = re.compile(r"^```sh\n(.*?)\n```$", re.MULTILINE | re.DOTALL)
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def test_readme_is_one_page() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= MAX_README_LINES, len(lines)


def test_readme_opens_with_the_install_and_the_test_command() -> None:
    install, tests = FENCE.findall(README.read_text(encoding="utf-8"))[:2]
    assert install.endswith("pip install -e . && mpm demo"), install
    assert install.startswith("python3 -m venv .venv"), install
    assert 'pip install -e ".[test]"' in tests and tests.endswith("pytest"), tests


def test_readme_links_point_at_files_that_exist() -> None:
    targets = [t for t in LINK.findall(README.read_text(encoding="utf-8")) if "://" not in t]
    assert any(t.startswith("docs/pages/") for t in targets), targets
    missing = [t for t in targets if not (ROOT / t).exists()]
    assert missing == [], missing


def test_every_page_the_readme_names_is_in_the_site_nav() -> None:
    nav = (ROOT / "docs" / "mkdocs.yml").read_text(encoding="utf-8")
    pages = {
        Path(t).name
        for t in LINK.findall(README.read_text(encoding="utf-8"))
        if t.startswith("docs/pages/") and t.endswith(".md")
    }
    assert pages and all(f": {page}" in nav for page in pages), pages
