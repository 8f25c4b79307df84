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
