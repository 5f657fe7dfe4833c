"""Pure-ASGI middleware: client identity and request body limits (both cheap enough to run
on every request, and neither reads more than it must)."""

from __future__ import annotations

import json
import re
import secrets
from http.cookies import SimpleCookie

from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["ClientIdMiddleware", "BodyLimitMiddleware", "CLIENT_COOKIE", "CLIENT_HEADER"]

CLIENT_COOKIE = "orepack_client"
CLIENT_HEADER = b"x-orepack-client"
_ID = re.compile(r"^[A-Za-z0-9_-]{8,64}$")


class ClientIdMiddleware:
    """Give every client an id: the ``orepack_client`` cookie, else the ``X-Orepack-Client``
    header (for scripts), else a new random id sent back as a cookie. Sessions and games
    belong to the id that created them."""

    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        cid, new = None, False
        for k, v in scope["headers"]:
            if k == CLIENT_HEADER and _ID.match(v.decode("latin-1")):
                cid = v.decode("latin-1")
            elif k == b"cookie" and cid is None:
                c = SimpleCookie()
                try:
                    c.load(v.decode("latin-1"))
                except Exception:
                    continue
                m = c.get(CLIENT_COOKIE)
                if m is not None and _ID.match(m.value):
                    cid = m.value
        if cid is None:
            cid, new = secrets.token_urlsafe(18), True
        scope.setdefault("state", {})["client_id"] = cid

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                headers.append((b"x-content-type-options", b"nosniff"))
                if new:
                    headers.append(
                        (
                            b"set-cookie",
                            f"{CLIENT_COOKIE}={cid}; Path=/; HttpOnly; SameSite=Strict; "
                            f"Max-Age=31536000".encode(),
                        )
                    )
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, send_with_cookie)


class BodyLimitMiddleware:
    """Refuse a request body over its limit with 413, before the app parses any of it.

    A declared ``Content-Length`` over the limit is refused at once; a body without one is
    read up to the limit and refused as soon as it goes over, then replayed to the app.

    Args:
        app: the ASGI app.
        default: limit in bytes for every path not in ``per_path``.
        per_path: path -> limit (the image upload gets its 10 MB plus multipart overhead).
    """

    def __init__(self, app: ASGIApp, default: int, per_path: dict[str, int] | None = None):
        self.app = app
        self.default = default
        self.per_path = per_path or {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        limit = self.per_path.get(scope["path"], self.default)
        for k, v in scope["headers"]:
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    await _refuse(send, 400, "bad Content-Length header")
                    return
                if n > limit:
                    await _refuse(send, 413, f"request body is {n} bytes; at most {limit} bytes")
                    return
        chunks: list[bytes] = []
        size = 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            body = msg.get("body", b"")
            size += len(body)
            if size > limit:
                await _refuse(send, 413, f"request body is over {limit} bytes")
                return
            chunks.append(body)
            if not msg.get("more_body", False):
                break
        replay = [{"type": "http.request", "body": b"".join(chunks), "more_body": False}]

        async def replay_receive() -> Message:
            if replay:
                return replay.pop()
            return await receive()

        await self.app(scope, replay_receive, send)


async def _refuse(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
