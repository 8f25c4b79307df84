"""The input files of the bench (rigs, sequences, studies): TOML read and validated alike.

A file is a path or the name of one shipped as package data; its text is parsed as TOML
and validated by a pydantic model. Every error names the file and the key, one line per
problem, in the error type of the kind of file.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, BeforeValidator, ConfigDict, ValidationError

M = TypeVar("M", bound=BaseModel)


class FileModel(BaseModel):
    """Base of the file models: unknown keys refused, and no value taken by coercion.

    Strict: `hold_s = true` or `repeats = "2"` is an error, not 1 s or two repeats; an
    integer where a number is asked for is a number. A TOML array for a tuple field
    (a band, a range) goes through FromList.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _list_to_tuple(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


FromList = BeforeValidator(_list_to_tuple)
"""For `Annotated[tuple[...], FromList]`: TOML has arrays, not tuples; strict wants tuples."""


def read_text(
    name: str | Path,
    *,
    package: str,
    shipped: Sequence[str],
    kind: str,
    error: type[ValueError],
    kinds: str | None = None,
) -> tuple[str, str]:
    """(text, source) of a file path or a shipped file's name; `error` if it cannot be read."""
    if isinstance(name, str) and name in shipped:
        ref = resources.files(package).joinpath(f"{name}.toml")
        return ref.read_text(encoding="utf-8"), f"<shipped {kind} {name}>"
    p = Path(name)
    try:
        return p.read_text(encoding="utf-8"), str(p)
    except OSError as e:
        raise error(
            f"{p}: cannot read the {kind} file ({e.strerror}); shipped {kinds or kind + 's'}: "
            f"{', '.join(shipped)}"
        ) from e
    except UnicodeDecodeError:
        raise error(f"{p}: not a text (UTF-8) file") from None


def parse_model(
    text: str,
    source: str,
    model: type[M],
    error: type[ValueError],
    label: Callable[[list[Any], dict[str, Any]], list[Any]] | None = None,
) -> tuple[M, dict[str, Any]]:
    """Parse TOML text and validate it; return the model and the raw data.

    `label` may rewrite an error's location (say, to name a list entry) before it is shown.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(f"{source}: not valid TOML: {e}") from e
    try:
        return model.model_validate(data), data
    except ValidationError as e:
        lines = []
        for err in e.errors():
            loc = list(err["loc"])
            if label is not None:
                loc = label(loc, data)
            key = ".".join(str(x) for x in loc)
            msg = err["msg"].removeprefix("Value error, ")
            lines.append(f"{source}: {key}: {msg}" if key else f"{source}: {msg}")
        raise error("\n".join(lines)) from None
