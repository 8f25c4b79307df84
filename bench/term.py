"""Terminal output shared by the commands."""

from __future__ import annotations

from rich.markup import escape


def error_text(message: object) -> str:
    """The error line the commands print: red "error:", then the message as plain text.

    Escaped, so that text in square brackets (such as the install hint
    `pip install "harpoon-bench[viewer]"`) is printed, not taken as rich markup.
    """
    return f"[bold red]error:[/] {escape(str(message))}"
