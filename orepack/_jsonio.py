"""Reading a JSON file with one clear error line for each way it can fail (used by the library,
instance and ESICUP readers), and writing a file whole or not at all (the caches, results and
checkpoints: :func:`atomic_path`)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .errors import OrepackError

__all__ = ["read_json", "atomic_path", "write_atomic"]


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A part file beside ``path`` (named by this process) for the block to write; renamed
    over ``path`` when the block ends, removed when it raises (an error, Ctrl-C). So a reader
    finds the old file or the new one, never half of one (after a kill -9, a stray part)."""
    p = Path(path)
    tmp = p.with_name(f"{p.name}.{os.getpid()}.part")
    try:
        yield tmp
        tmp.replace(p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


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
