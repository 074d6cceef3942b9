"""The docs' terminal sessions are executed: README.md and docs/pages/*.md.

Why Sybil: it parses Markdown itself (fenced blocks, with line numbers for the
failure), lets a project add a parser for its own kind of block in a few lines, and
keeps one namespace per document, so a page's sessions run in order and share its
background processes. pytest-examples only runs Python blocks; prysk (cram) runs
shell sessions but only from its own ``.t`` files, so the pages would have to be
copied into them and could drift again. The ``console`` block format and the ``...``
wildcard are described in :mod:`tests.console_examples`.

The parser and the matcher are tested here too, so a page with no console block
still leaves a test that fails if they break.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from sybil import Sybil

from tests.console_examples import (
    ConsoleParser,
    matches,
    parse_session,
    session_setup,
    teardown,
)

ROOT = Path(__file__).resolve().parent.parent
DOCUMENTS = sorted(
    str(p.relative_to(ROOT)) for p in [ROOT / "README.md", *(ROOT / "docs" / "pages").glob("*.md")]
)


@pytest.mark.parametrize("name", DOCUMENTS)
def test_console_sessions_of_the_docs_run_as_written(name: str, tmp_path: Path) -> None:
    document = Sybil(parsers=[ConsoleParser()]).parse(ROOT / name)
    examples = list(document)
    if not examples:
        pytest.skip(f"{name} has no console block")
    session_setup(document.namespace, tmp_path)
    try:
        for example in examples:
            example.evaluate()
    finally:
        teardown(document.namespace)


def test_a_session_parses_into_commands_and_their_output() -> None:
    steps = parse_session(
        "$ mpm sim gain-g21 &\n$ mpm proposals --all \\\n    --json\n[]\n$ echo a\na\nb\n"
    )
    assert [s.command for s in steps] == [
        "mpm sim gain-g21 &",
        "mpm proposals --all --json",
        "echo a",
    ]
    assert [s.expected for s in steps] == [None, "[]", "a\nb"]


@pytest.mark.parametrize(
    ("expected", "actual", "ok"),
    [
        ("proposal p... for mill", "proposal p9414122bec for mill\n", True),
        ("a ...\nz", "a b\nc\nz", True),
        ("se 4.56e-06", "se 4.563895230713641e-06", False),
        ("(se -)", "(se None)", False),
        ("x", "x\ny", False),
    ],
)
def test_the_wildcard_matches_variable_parts_only(expected: str, actual: str, ok: bool) -> None:
    assert matches(expected, actual) is ok


def test_a_wrong_sample_output_fails_the_document(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("Text.\n\n```console\n$ echo 'se 4.563895230713641e-06'\nse 4.56e-06\n```\n")
    document = Sybil(parsers=[ConsoleParser()]).parse(page)
    session_setup(document.namespace, tmp_path / "run")
    (example,) = list(document)
    with pytest.raises(Exception, match=re.escape("expected:\nse 4.56e-06")):
        example.evaluate()
