"""Reading one JSON input file with the errors every reader of redpar's files gives: a missing, unreadable or
directory path is :class:`~redpar.errors.InvalidInputError` (CLI exit 3), content that is not JSON (or holds
NaN/Infinity, or nests beyond the parser) the error class the caller names, each one line naming the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import InvalidInputError, RedparError

__all__ = ["read_json"]


def _reject_constant(name: str) -> Any:
    raise ValueError(f"non-finite number {name} is not allowed")


def read_json(path: str | Path, what: str, malformed: type[RedparError] = InvalidInputError) -> Any:
    """The parsed content of the JSON file ``path``, a ``what`` (e.g. "artifact", "tuned-gains" file):
    InvalidInputError when it cannot be read, ``malformed`` when its text is not JSON."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise InvalidInputError(f"{path}: no such {what} file") from exc
    except IsADirectoryError as exc:
        raise InvalidInputError(f"{path}: cannot read the {what} file: it is a directory") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"{path}: cannot read the {what} file: {exc}") from exc
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise malformed(f"{path}: not a {what} file: JSON nested too deeply") from None
    except ValueError as exc:  # malformed JSON, NaN/Infinity, a number of more digits than Python converts
        raise malformed(f"{path}: not valid JSON: {exc}") from exc
