"""docs/validation.md is what `python -m tests.validation.report` writes now.

The whole text holds numbers to four digits, which another numpy or CPU may move in the
last place; the summary at its top holds the counts and whole newtons, which say whether
the document still tells what the code finds.
"""

from __future__ import annotations

from pathlib import Path

from tests.validation.report import build

DOC = Path(__file__).resolve().parents[2] / "docs" / "validation.md"


def _section(text: str, heading: str) -> list[str]:
    lines = text.splitlines()
    start = lines.index(heading)
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith(("## ", "|"))), None)
    return lines[start:end]


def test_the_committed_summary_is_the_one_the_code_writes() -> None:
    committed = _section(DOC.read_text(encoding="utf-8"), "## In short")
    assert len(committed) > 5
    assert committed == _section(build(), "## In short"), (
        "docs/validation.md is stale: run `python -m tests.validation.report`"
    )
