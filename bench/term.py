"""Terminal output shared by the commands."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer
from rich.console import Console, RenderableType
from rich.markup import escape
from rich.measure import Measurement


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


def quiet_stream(stream: object) -> None:
    """Point stdout or stderr at the null device after its reader went away (a closed pipe).

    What is still buffered, and the interpreter's last flush, then go nowhere instead of
    raising BrokenPipeError again at exit. Any other stream is left alone.
    """
    if stream is not sys.stdout and stream is not sys.stderr:
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, stream.fileno())
    except (OSError, ValueError):  # no real file behind it (a test runner's capture)
        pass
    finally:
        os.close(devnull)


class ResultConsole(Console):
    """A command's output (stdout, or stderr for `run`'s live table and messages).

    A reader that goes away (`| head`, a killed `| tee`) ends the output, not the command:
    the rest prints to nowhere and the command ends with its own exit code (rich's default
    is SystemExit(1), which inside a run would end it, and for `run` would read as "a row
    failed its criteria"). And a table is never cut to fit.
    """

    def on_broken_pipe(self) -> None:
        quiet_stream(self.file)  # stdout or stderr; not a file the caller gave
        self.quiet = True

    def print_whole(self, table: RenderableType) -> None:
        """Print a table without cutting a cell: wider than the terminal (or 80 columns in
        a file or a pipe), its lines wrap there, but every value stays whole."""
        wide = Measurement.get(self, self.options.update(width=10_000), table).maximum
        if wide <= self.width:
            self.print(table)
        else:
            wider = ResultConsole(
                width=wide,
                file=self.file,
                quiet=self.quiet,
                force_terminal=self.is_terminal,
                no_color=self.no_color,
                color_system=self.color_system,  # type: ignore[arg-type]
            )
            wider.print(table)
            self.quiet = self.quiet or wider.quiet


def echo(text: str) -> None:
    """Print a line of plain output (JSON, a status line) to stdout.

    As for ResultConsole: a reader that goes away (`--json | head`) ends the output, not
    the command, which still ends with its own exit code (click's would be 1).
    """
    try:
        typer.echo(text)
        sys.stdout.flush()
    except BrokenPipeError:
        quiet_stream(sys.stdout)
