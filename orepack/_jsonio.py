"""Reading a JSON file with one clear error line for each way it can fail (used by the library,
instance and ESICUP readers)."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import OrepackError

__all__ = ["read_json"]


def read_json(path: str | Path, error: type[OrepackError] = OrepackError) -> object:
    """The parsed content of ``path``.

    Raises:
        error: the file is missing, unreadable or not valid JSON (one line naming the file).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise error(f"{p}: no such file") from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as e:
        raise error(f"{p}: cannot read ({e.__class__.__name__})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{p}: not valid JSON (line {e.lineno}, column {e.colno})") from None
