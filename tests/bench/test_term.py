"""Error lines print square brackets as text (a pip extra is not rich markup)."""

from __future__ import annotations

from rich.console import Console

from bench.term import error_text


def test_error_text_keeps_brackets() -> None:
    con = Console(record=True, width=200)
    con.print(error_text('Rerun is not installed: pip install "harpoon-bench[viewer]"'))
    text = con.export_text()
    assert 'pip install "harpoon-bench[viewer]"' in text
    assert text.startswith("error:")
