"""Square brackets print as text (a pip extra, a default in --help), not as rich markup."""

from __future__ import annotations

import pytest
from rich.console import Console
from typer.testing import CliRunner

from bench.cli import app
from bench.term import error_text


def test_error_text_keeps_brackets() -> None:
    con = Console(record=True, width=200)
    con.print(error_text('Rerun is not installed: pip install "harpoon-bench[viewer]"'))
    text = con.export_text()
    assert 'pip install "harpoon-bench[viewer]"' in text
    assert text.startswith("error:")


@pytest.mark.parametrize(
    ("command", "shown"),
    [
        (["recover", "--help"], "Output file [default: RUN.recovered.mcap]."),
        (["calibrate", "fit", "--help"], "file to write [default: ./<points>.cal.json]."),
        (["calibrate", "settle", "--help"], "t_s, mass_kg or torque_nm, [series]."),
        (["compare", "--help"], "Model parameters (TOML) [default: the model's defaults]."),
        (["compare", "--help"], "[default: as recorded; for a recording without it, the model's"),
        (["compare", "--help"], "within [start/5, start*5] unless --bounds says otherwise."),
    ],
)
def test_help_keeps_the_bracketed_text(command: list[str], shown: str) -> None:
    # rich reads "[default: ...]" as markup and drops it unless the bracket is escaped
    res = CliRunner().invoke(app, command, env={"COLUMNS": "200"})
    assert res.exit_code == 0
    text = " ".join(res.output.replace("│", " ").split())  # help wraps inside a box
    assert shown in text


def test_a_result_console_whose_reader_went_away_stops_printing_and_does_not_exit() -> None:
    from bench.term import ResultConsole

    class ClosedPipe:
        writes = 0

        def write(self, _text: str) -> int:
            ClosedPipe.writes += 1
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self) -> None:
            pass

    con = ResultConsole(file=ClosedPipe(), width=80)  # type: ignore[arg-type]
    con.print("first")  # rich's own Console raises SystemExit(1) here
    con.print("second")
    assert con.quiet and ClosedPipe.writes == 1


def test_commands_that_print_to_a_closed_pipe_end_with_their_own_exit_code() -> None:
    # `harpoon-bench replay RUN.mcap | head -1`: the reader goes; the command's code stays.
    import subprocess
    import sys

    from recordings.samples import path as sample

    code = "import sys; from bench.cli import app; sys.argv[0] = 'harpoon-bench'; app()"
    for args, expected in (
        (["replay", str(sample("engagements-500rpm.mcap"))], 0),
        (["replay", str(sample("engagements-500rpm.mcap")), "--json"], 0),
        (["info", str(sample("engagements-500rpm.mcap")), "--json"], 0),
        (["simulate", "--topology", "rig", "--synchronizer", "unilateral"], 0),
        (["simulate", "--topology", "rig", "--synchronizer", "unilateral", "--json"], 0),
    ):
        proc = subprocess.Popen(
            [sys.executable, "-c", code, *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        assert proc.stdout is not None
        proc.stdout.close()  # gone before the first line
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == expected, (args, err.decode())
        assert b"Traceback" not in err and b"BrokenPipe" not in err, err.decode()
