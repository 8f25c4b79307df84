"""Terminal output shared by the commands."""

from __future__ import annotations

from pathlib import Path

from rich.markup import escape


def error_text(message: object) -> str:
    """The error line the commands print: red "error:", then the message as plain text.

    Escaped, so that text in square brackets (such as the install hint
    `pip install "harpoon-bench[viewer]"`) is printed, not taken as rich markup.
    """
    return f"[bold red]error:[/] {escape(str(message))}"


def output_problem(option: str, path: Path, exts: tuple[str, ...] = (), *, force: bool) -> str:
    """Why a command must not write ``path`` ("" if it may), checked before any work.

    The extension (one of ``exts``, if any), an existing folder to write in, not a folder
    itself, and not an existing file unless ``force``: no output replaced unasked.
    """
    if exts and path.suffix.lower() not in exts:
        return f"{option} {path}: the extension must be {' or '.join(exts)}"
    folder = path.resolve().parent
    if not folder.is_dir():
        return f"{option} {path}: the folder {folder} does not exist"
    if path.is_dir():
        return f"{option} {path}: is a folder"
    if path.exists() and not force:
        return f"{option} {path}: exists already; --force to replace it"
    return ""
