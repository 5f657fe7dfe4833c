"""Slow clients: a connection whose request headers do not arrive in time is closed.

uvicorn times out only an idle keep-alive connection; a client that sends half a request
line, or its headers one byte a minute, held its connection (and its buffers) forever. The
lab serves through :class:`LabH11Protocol`, uvicorn's h11 protocol with one more timer:
armed when the connection opens and after every response, cancelled when a request's headers
are complete. The body is timed by :class:`app.middleware.BodyLimitMiddleware` (408 when
it does not arrive within ``settings.request_timeout_s``).
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = ["LabH11Protocol", "protocol_with_header_timeout"]


class LabH11Protocol(H11Protocol):
    """uvicorn's h11 protocol, closing a connection whose request headers take longer than
    :attr:`header_timeout_s` (set by :func:`protocol_with_header_timeout`)."""

    header_timeout_s: float = 30.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def _waiting(self) -> bool:
        """No request is being served: the next one's headers are awaited."""
        return self.cycle is None or self.cycle.response_complete

    def _arm(self) -> None:
        self._disarm()
        if not self._waiting():
            return  # a pipelined request already started
        self._waiting_for = self.cycle  # the headers of the cycle after this one
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._expire)

    def _disarm(self) -> None:
        t = getattr(self, "_header_timer", None)
        if t is not None:
            t.cancel()
        self._header_timer = None

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if getattr(self, "_header_timer", None) is not None and self.cycle is not self._waiting_for:
            self._disarm()  # a new request's headers arrived

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():
            self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _expire(self) -> None:
        self._header_timer = None
        if self._waiting() and not self.transport.is_closing():
            self.transport.close()


def protocol_with_header_timeout(seconds: float) -> type[Any]:
    """:class:`LabH11Protocol` with this header timeout (uvicorn builds one per connection)."""
    return type("LabH11Protocol", (LabH11Protocol,), {"header_timeout_s": float(seconds)})
