"""Errors the API answers with a 4xx, and the one shape of every error body.

Every :class:`orepack.errors.OrepackError` (bad input found by the library) becomes 422 with
its message; the subclasses here pick another status. Every error the lab answers (these,
request validation, unknown routes, the middleware's 400/413) has the body
``{"detail": "<one line>"}``, with ``"errors": [{"loc": [...], "msg": "..."}]`` added when a
request failed validation (see :func:`error_response`, docs/lab.md).
"""

from __future__ import annotations

import json
from typing import Any

from orepack.errors import OrepackError

__all__ = [
    "OrepackError",
    "NotFound",
    "Gone",
    "Forbidden",
    "Conflict",
    "TooLarge",
    "Unsupported",
    "LabFull",
    "Unavailable",
    "LabStartupError",
    "status_of",
    "error_response",
    "validation_detail",
    "clean_text",
]


class NotFound(OrepackError):
    """No such session, game or ore (404)."""

    status = 404


class Gone(NotFound):
    """A session or game of this client that the lab let go (evicted for room, or idle):
    410 with the reason, so a client learns why (another client's id stays 404). A kind of
    :class:`NotFound` for the code that only asks whether it is there."""

    status = 410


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


def clean_text(text: Any, limit: int = 300) -> str:
    """``text`` as a string that always encodes: lone surrogates and other unencodable
    characters escaped (``\\ud800``), cut to ``limit`` characters."""
    s = text if isinstance(text, str) else str(text)
    s = s.encode("utf-8", "backslashreplace").decode("utf-8")
    return s if len(s) <= limit else s[: limit - 1] + "…"


def _loc(loc: Any) -> list[str | int]:
    from .schemas import BODY_TAGS  # here: app.schemas imports the policies

    loc = list(loc)
    if len(loc) > 1 and loc[0] == "body" and loc[1] in BODY_TAGS:
        del loc[1]  # the model a body of several kinds was read as, not a field
    return [p if isinstance(p, int) and not isinstance(p, bool) else clean_text(p, 80) for p in loc]


def validation_detail(errors: list[dict[str, Any]]) -> tuple[str, list[dict[str, Any]]]:
    """A one-line message and the ``errors`` list of a failed request validation. The
    offending input is never echoed (it may be NaN or hold lone surrogates, which JSON
    cannot carry)."""
    out = []
    for e in errors[:20]:
        loc = _loc(e.get("loc", ()))
        out.append({"loc": loc, "msg": clean_text(e.get("msg", "invalid"), 200)})
    parts = []
    for e in out[:3]:
        where = ".".join(str(p) for p in e["loc"] if p != "body") or "body"
        parts.append(f"{where}: {e['msg']}")
    more = f" (and {len(out) - 3} more)" if len(out) > 3 else ""
    return "invalid request: " + "; ".join(parts) + more, out


def error_response(status: int, detail: Any, errors: list[dict[str, Any]] | None = None) -> Any:
    """The JSON response of an error: ``{"detail"}`` (+ ``"errors"``), ASCII-encoded, so no
    input can make the error itself fail to encode."""
    from starlette.responses import Response

    body: dict[str, Any] = {"detail": clean_text(detail, 2000)}
    if errors is not None:
        body["errors"] = errors
    return Response(
        json.dumps(body, ensure_ascii=True, allow_nan=False),
        status_code=status,
        media_type="application/json",
    )
