"""Errors the API answers with a 4xx. Every :class:`orepack.errors.OrepackError` (bad input
found by the library) becomes 422 with its message; these subclasses pick another status."""

from __future__ import annotations

from orepack.errors import OrepackError

__all__ = [
    "OrepackError",
    "NotFound",
    "Forbidden",
    "Conflict",
    "TooLarge",
    "Unsupported",
    "LabFull",
    "Unavailable",
    "LabStartupError",
    "status_of",
]


class NotFound(OrepackError):
    """No such session, game or ore (404)."""

    status = 404


class Forbidden(OrepackError):
    """The client may not do this: delete an ore another client saved (403)."""

    status = 403


class Conflict(OrepackError):
    """The request clashes with the current state: a forbidden move, a finished episode, a
    name already taken (409)."""

    status = 409


class TooLarge(OrepackError):
    """An upload or body over the limits (413)."""

    status = 413


class Unsupported(OrepackError):
    """A file type the lab does not read (415)."""

    status = 415


class LabFull(OrepackError):
    """Too many sessions (429)."""

    status = 429


class Unavailable(OrepackError):
    """A part of the lab that is not installed or not built yet (503)."""

    status = 503


class LabStartupError(OrepackError):
    """The lab cannot start: a port is taken (the CLI prints the message, exit 2)."""


def status_of(e: OrepackError) -> int:
    return int(getattr(e, "status", 422))
