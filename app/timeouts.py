"""Slow clients: a connection whose request headers do not arrive in time is closed.

uvicorn times out only an idle keep-alive connection; a client that sends half a request
line, or its headers one byte a minute, held its connection (and its buffers) forever. The
lab serves through uvicorn's httptools protocol (its C parser; h11, pure Python, where
httptools is not installed or ``settings.http`` says so) with one more timer
(:class:`HeaderTimeout`): armed when the connection opens and after every response, cancelled
when a request's headers are complete. The body is timed by :class:`app.middleware.BodyLimitMiddleware` (408 when
it does not arrive within ``settings.request_timeout_s``).
"""

from __future__ import annotations

import asyncio
from typing import Any

__all__ = ["HeaderTimeout", "http_protocol", "protocol_with_header_timeout"]


class HeaderTimeout:
    """Mixed into a uvicorn HTTP protocol (h11 or httptools: both set ``self.cycle`` when a
    request's headers are complete and call ``on_response_complete``): closes a connection
    whose request headers take longer than :attr:`header_timeout_s`."""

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


def http_protocol(http: str = "auto") -> type[Any]:
    """uvicorn's protocol class for ``http`` ("auto": httptools when installed, else h11)."""
    if http in ("auto", "httptools"):
        try:
            from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

            return HttpToolsProtocol
        except ImportError:
            if http == "httptools":
                raise
    from uvicorn.protocols.http.h11_impl import H11Protocol

    return H11Protocol


def protocol_with_header_timeout(seconds: float, http: str = "auto") -> type[Any]:
    """``http``'s protocol with :class:`HeaderTimeout` at this many seconds (uvicorn builds
    one per connection)."""
    base = http_protocol(http)
    return type("LabHTTPProtocol", (HeaderTimeout, base), {"header_timeout_s": float(seconds)})
