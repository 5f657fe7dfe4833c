"""Pure-ASGI middleware: who may use the lab (Host, Origin and token checks, also applied to
the Viser websocket), client identity and request body limits. All cheap enough to run on
every request, and none reads more than it must.

Why ASGI middleware and not FastAPI dependencies: these checks must run before anything
else, on every path (pages, static files, the API docs, websockets, unknown routes), and
refuse a request before its body is read or a route is matched; a dependency runs only on
the routes that declare it, after the body has been parsed. The Viser websocket is served
by Viser's own server, so :func:`guard_viser` applies the same :class:`Access` rules there.

Why one file of near 600 lines: it is the lab's whole perimeter, everything that runs
before a route, and a security review reads it as one. The ``Host``, ``Origin`` and token
rules (:class:`Access`) are applied by the HTTP middleware and by the Viser websocket guard
alike, and the three middlewares answer their refusals through the same helpers
(:func:`_deny`, :func:`_refuse`, :func:`_respond`), so a refusal looks the same wherever it
comes from; split, each part would import the others' private helpers.
"""

from __future__ import annotations

import functools
import hashlib
import html
import ipaddress
import json
import logging
import re
import secrets
import socket
from collections.abc import Iterable
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qsl, urlencode, urlsplit

import anyio
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = [
    "Access",
    "AccessMiddleware",
    "ClientIdMiddleware",
    "BodyLimitMiddleware",
    "access_of",
    "guard_viser",
    "CLIENT_COOKIE",
    "CLIENT_HEADER",
    "TOKEN_COOKIE",
]

log = logging.getLogger("orepack.lab")

CLIENT_COOKIE = "orepack_client"
CLIENT_HEADER = b"x-orepack-client"
_ID = re.compile(r"^[A-Za-z0-9_-]{8,64}$")

TOKEN_COOKIE = "orepack_token"
"""Prefix of the token cookie; the full name carries the lab's port (``orepack_token_8000``),
so two labs on one machine keep their own tokens (cookies are per host, not per port)."""
TOKEN_QUERY = "token"
_OPEN_PATHS = frozenset({"/api/health"})
_UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def _hostname(host: str) -> str:
    """``name`` of a Host value ``name[:port]`` or ``[v6][:port]``, lower case."""
    h = host.strip().lower()
    if h.startswith("["):
        return h[1 : h.find("]")] if "]" in h else h[1:]
    if h.count(":") == 1:
        h = h.split(":", 1)[0]
    return h.rstrip(".")


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
        return True
    except ValueError:
        return False


def client_owner(client_id: str) -> str:
    """What the user library records as an ore's owner: a hash of the client id (the id is
    the client's secret cookie, so it is not written to disk as is)."""
    return hashlib.sha256(b"orepack-client:" + client_id.encode()).hexdigest()[:32]


@dataclass
class Access:
    """Who may use the lab: the ``Host`` names served, the token (None: none is asked for)
    and the lab's ports (an ``Origin`` on the same host name and one of these ports is the
    lab's own page).

    ``Host``: an IP address (DNS rebinding needs a name the attacker controls), a name
    without a dot (``localhost``, this machine's short name, the test client's
    ``testserver``), ``*.localhost``, this machine's fully qualified name, the bind address,
    or a name in ``allowed_hosts`` (``*``: any). Anything else is refused with 403.

    ``Origin``: checked on websocket upgrades and on POST/PUT/PATCH/DELETE; absent (a script)
    is fine, otherwise it must be the lab's own page (the same host name, the pages or the
    Viser port, or exactly the ``Host`` of the request).
    """

    token: str | None
    allowed_hosts: frozenset[str] = frozenset()
    ports: set[int] = field(default_factory=set)
    warn_open: bool = False  # a non-loopback host served without a token

    @classmethod
    def from_settings(cls, settings: Any) -> Access:
        from .settings import is_loopback

        token = settings.token
        if token is None and settings.token_required:
            token = secrets.token_hex(24)
        if settings.no_token:
            token = None
        names = {h.strip().lower().rstrip(".") for h in settings.allowed_hosts if h.strip()}
        names.add(_hostname(settings.host))
        ports = {p for p in (settings.port, settings.viser_port) if p}
        return cls(
            token=token,
            allowed_hosts=frozenset(names),
            ports=ports,
            warn_open=settings.no_token and not is_loopback(settings.host),
        )

    # ------------------------------------------------------------------ checks
    def host_allowed(self, host: str | None) -> bool:
        if host is None:
            return True  # HTTP/1.0 without Host: not a browser
        name = _hostname(host)
        if not name:
            return False
        if "*" in self.allowed_hosts or name in self.allowed_hosts:
            return True
        if _is_ip(name) or "." not in name or name.endswith(".localhost"):
            return True
        return name in _machine_names()  # looked up only now: getfqdn may wait for DNS

    def origin_allowed(self, origin: str | None, host: str | None) -> bool:
        if origin is None:
            return True  # not sent by a browser page
        try:
            u = urlsplit(origin)
            port = u.port
        except ValueError:
            return False
        if u.scheme not in ("http", "https") or not u.hostname:
            return False
        if host is not None and u.netloc.lower() == host.strip().lower():
            return True
        if host is None or u.hostname.rstrip(".") != _hostname(host):
            return False
        port = port or (443 if u.scheme == "https" else 80)
        return port in self.ports

    def token_ok(self, candidate: str | None) -> bool:
        if self.token is None:
            return True
        return candidate is not None and secrets.compare_digest(
            candidate.encode("utf-8", "replace"), self.token.encode()
        )

    def cookie_name(self, port: int | None) -> str:
        return f"{TOKEN_COOKIE}_{port}" if port else TOKEN_COOKIE

    def credentials(self, headers: Iterable[tuple[bytes, bytes]], query: str) -> dict[str, Any]:
        """The token candidates of a request: ``bearer`` (Authorization header), ``query``
        (``?token=``) and ``cookies`` (every ``orepack_token*`` cookie value)."""
        out: dict[str, Any] = {"bearer": None, "query": None, "cookies": [], "host": None}
        for k, v in headers:
            if k == b"authorization":
                val = v.decode("latin-1").strip()
                if val[:7].lower() == "bearer ":
                    out["bearer"] = val[7:].strip()
            elif k == b"cookie":
                c = _cookies(v)
                out["cookies"] += [m.value for n, m in c.items() if n.startswith(TOKEN_COOKIE)]
            elif k == b"host":
                out["host"] = v.decode("latin-1")
            elif k == b"origin":
                out["origin"] = v.decode("latin-1")
        for k, v in parse_qsl(query, keep_blank_values=True):
            if k == TOKEN_QUERY:
                out["query"] = v
        return out


def _cookies(header: bytes) -> SimpleCookie:
    """The cookies of one ``Cookie`` header (none when it does not parse)."""
    c = SimpleCookie()
    try:
        c.load(header.decode("latin-1"))
    except Exception:
        return SimpleCookie()
    return c


@functools.cache
def _machine_names() -> frozenset[str]:
    """This machine's host name and fully qualified name, lower case."""
    out = set()
    for fn in (socket.gethostname, socket.getfqdn):
        try:
            out.add(_hostname(fn()))
        except OSError:
            pass
    return frozenset(out)


def access_of(lab: Any) -> Access:
    """The lab's :class:`Access`, made from its settings on first use (one token per lab)."""
    acc = getattr(lab, "access", None)
    if not isinstance(acc, Access):
        acc = Access.from_settings(lab.settings)
        lab.access = acc
    return acc


class AccessMiddleware:
    """Refuse requests the lab must not serve, before anything else runs:

    * a ``Host`` the lab does not answer to (DNS rebinding) -> 403;
    * a websocket upgrade or a POST/PUT/PATCH/DELETE from another site's page (``Origin``)
      -> 403;
    * when a token is set, a request without it -> 401. The token is accepted as
      ``Authorization: Bearer TOKEN`` (scripts), as ``?token=TOKEN`` (the printed address:
      the answer sets the cookie, and a page is redirected to the same address without
      the token) or as the ``orepack_token_PORT`` cookie. ``/api/health`` stays open.

    Args:
        app: the ASGI app.
        access: what is allowed (:func:`access_of`).
    """

    def __init__(self, app: ASGIApp, access: Access):
        self.app = app
        self.access = access

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        acc = self.access
        cred = acc.credentials(scope["headers"], scope.get("query_string", b"").decode("latin-1"))
        host = cred["host"]
        if not acc.host_allowed(host):
            await _deny(
                scope,
                send,
                403,
                f"this lab does not answer to the host name {_hostname(host or '')!r}; "
                "start it with --allowed-host NAME to serve it under that name",
            )
            return
        method = scope.get("method", "GET")
        if (scope["type"] == "websocket" or method in _UNSAFE) and not acc.origin_allowed(
            cred.get("origin"), host
        ):
            await _deny(
                scope, send, 403, f"requests from pages of {cred.get('origin')!r} are refused"
            )
            return
        if acc.token is None or scope["path"] in _OPEN_PATHS:
            await self.app(scope, receive, send)
            return
        port = (scope.get("server") or (None, None))[1]
        bearer = cred["bearer"]
        if bearer is not None:
            if acc.token_ok(bearer):
                # a script holding the token: the lab's operator (may delete any user ore)
                scope.setdefault("state", {})["token_bearer"] = True
                await self.app(scope, receive, send)
            else:
                await _deny(scope, send, 401, "wrong token in the Authorization header")
            return
        by_cookie = any(acc.token_ok(c) for c in cred["cookies"])
        by_query = cred["query"] is not None and acc.token_ok(cred["query"])
        if not (by_cookie or by_query):
            await _deny(
                scope,
                send,
                401,
                "this lab needs its token: open the address `orepack lab` printed "
                "(it ends in ?token=...), or send the header 'Authorization: Bearer TOKEN'",
            )
            return
        cookie = (
            (
                f"{acc.cookie_name(port)}={acc.token}; Path=/; HttpOnly; SameSite=Lax; "
                "Max-Age=2592000"
            ).encode()
            if by_query
            else None
        )
        if cred["query"] is not None and _is_page(scope):
            # a page opened with ?token= (the printed address, opened again once the cookie
            # is set too): set the cookie and drop the token from the address bar
            qs = scope.get("query_string", b"").decode("utf-8", "replace")
            rest = [(k, v) for k, v in parse_qsl(qs, keep_blank_values=True) if k != TOKEN_QUERY]
            loc = scope["path"] + ("?" + urlencode(rest) if rest else "")
            headers = [(b"location", loc.encode("latin-1", "replace"))]
            headers += [(b"set-cookie", cookie)] if cookie else []
            await _respond(send, 303, headers + [(b"cache-control", b"no-store")], b"")
            return
        if cookie is None:
            await self.app(scope, receive, send)
            return

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), (b"set-cookie", cookie)]
            await send(message)

        await self.app(scope, receive, send_with_cookie)


def _is_page(scope: Scope) -> bool:
    """A GET or HEAD of anything but the API (a page, a static file): its address may be
    redirected without the token."""
    path = scope["path"]
    return (
        scope["type"] == "http"
        and scope.get("method") in ("GET", "HEAD")
        and not path.startswith("/api/")
        and path != "/openapi.json"
    )


def _wants_html(scope: Scope) -> bool:
    if scope["path"].startswith("/api/") or scope["path"] == "/openapi.json":
        return False
    for k, v in scope["headers"]:
        if k == b"accept":
            return b"text/html" in v
    return False


_LOGIN = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>Token needed · orepack lab</title>
<style>body{{font:15px system-ui,sans-serif;max-width:34rem;margin:12vh auto;padding:0 1rem;color:#0f172a}}
input{{font:inherit;padding:.4rem;width:22rem}}button{{font:inherit;padding:.4rem .8rem}}
code{{background:#f1f5f9;padding:0 .2rem}}</style></head><body>
<h1>This lab needs its token</h1>
<p>Open the address <code>orepack lab</code> printed when it started (it ends in
<code>?token=...</code>), or paste the token here:</p>
<form method="get" action="{path}"><input name="token" aria-label="token" autocomplete="off" autofocus>
<button type="submit">Open</button></form></body></html>
"""


async def _deny(scope: Scope, send: Send, status: int, detail: str) -> None:
    if scope["type"] == "websocket":
        # refused before the handshake: the client sees an HTTP error, not a socket
        if "websocket.http.response" in scope.get("extensions", {}):
            await send({"type": "websocket.http.response.start", "status": status, "headers": []})
            await send({"type": "websocket.http.response.body", "body": detail.encode()})
        else:
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
        return
    if status == 401 and scope.get("method") in ("GET", "HEAD") and _wants_html(scope):
        body = _LOGIN.format(path=html.escape(scope["path"], quote=True)).encode()
        headers = [(b"content-type", b"text/html; charset=utf-8")]
        headers += [(b"www-authenticate", b"Bearer"), (b"cache-control", b"no-store")]
        await _respond(send, 401, headers, body)
        return
    extra = [(b"www-authenticate", b"Bearer")] if status == 401 else []
    await _refuse(send, status, detail, extra)


# ---------------------------------------------------------------------- the Viser websocket
def guard_viser(server: Any, access: Access) -> None:
    """Give the Viser server the checks of :class:`AccessMiddleware`: every websocket is
    checked for its ``Host``, its ``Origin`` and (when the lab has one) its token, right
    after the handshake and before Viser sends or reads a single message; a refused one is
    closed with code 1008 (policy violation).

    Viser has no option for this: its websocket server (``websockets.serve`` inside
    ``viser.infra``) accepts any ``Origin``. The check is added as the last of its
    connection callbacks, which run before its message loops start, and reads the
    handshake request of the connection. The token comes as the ``orepack_token_PORT``
    cookie (the browser sends the cookie of the lab's pages to the Viser port too: cookies
    are per host, not per port), as ``Authorization: Bearer`` or as ``?token=`` on the
    websocket address (scripts).

    Raises:
        RuntimeError: this Viser version does not expose what the check needs (the lab
            then refuses to start the Viser view rather than serve it unchecked).
    """
    ws = getattr(server, "_websock_server", None)
    live = getattr(ws, "_live_connections", None)
    if ws is None or not isinstance(live, dict) or not hasattr(ws, "on_client_connect"):
        raise RuntimeError(
            "this Viser version does not let the lab check websocket origins and tokens; "
            "install viser 1.1 or start the lab with OREPACK_LAB_VISER=false"
        )

    async def check(conn: Any) -> None:
        connection = live.get(conn.client_id)
        request = getattr(connection, "request", None)
        if connection is None or request is None:
            return
        why = viser_refusal(access, list(request.headers.raw_items()), request.path)
        if why is not None:
            log.warning("Viser websocket refused: %s", why)
            await connection.close(1008, why[:120])

    ws.on_client_connect(check)
    access.ports.add(int(server.get_port()))
    # a tab that connected between Viser's start and this line reconnects and is checked
    ws.disconnect_all_clients()


def viser_refusal(access: Access, headers: list[tuple[str, str]], path: str) -> str | None:
    """Why a Viser websocket with these handshake headers must be refused, or None."""
    raw = [(k.lower().encode("latin-1"), v.encode("latin-1", "replace")) for k, v in headers]
    query = path.partition("?")[2]
    cred = access.credentials(raw, query)
    host = cred["host"]
    if not access.host_allowed(host):
        return f"host {host!r} is not served"
    if not access.origin_allowed(cred.get("origin"), host):
        return f"origin {cred.get('origin')!r} is not the lab's page"
    if access.token is not None:
        cands = [cred["bearer"], cred["query"], *cred["cookies"]]
        if not any(access.token_ok(c) for c in cands if c is not None):
            return "the lab's token is missing (open the lab's pages first)"
    return None


_DOCS_PATHS = frozenset({"/docs", "/redoc"})
# The API docs load everything from the lab (the assets of fastapi-offline): the policy keeps
# it so, e.g. ReDoc's attribution logo from its CDN is not fetched (nothing leaves the lab).
_DOCS_CSP = (
    b"default-src 'self'; img-src 'self' data:; style-src 'self' 'unsafe-inline'; "
    b"script-src 'self' 'unsafe-inline'; worker-src 'self' blob:; connect-src 'self'"
)


class ClientIdMiddleware:
    """Give every client an id: the ``orepack_client`` cookie, else the ``X-Orepack-Client``
    header (for scripts), else one sent back as a cookie: a new random id for a browser
    (a ``User-Agent`` starting ``Mozilla/``: it keeps the cookie), and for any other client
    an id derived from its address and ``User-Agent`` (a keyed hash, secret to the lab), so
    a script that keeps no cookies still finds what it created. Sessions and games belong
    to the id that created them."""

    def __init__(self, app: ASGIApp):
        self.app = app
        self._key = secrets.token_bytes(16)

    def _derived(self, scope: Scope, agent: bytes) -> str:
        addr = str((scope.get("client") or ("", 0))[0]).encode()
        mac = hashlib.blake2b(addr + b"\0" + agent, key=self._key, digest_size=18)
        return "s-" + mac.hexdigest()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        cid, new, agent = None, False, b""
        for k, v in scope["headers"]:
            if k == CLIENT_HEADER and _ID.match(v.decode("latin-1")):
                cid = v.decode("latin-1")
            elif k == b"cookie" and cid is None:
                m = _cookies(v).get(CLIENT_COOKIE)
                if m is not None and _ID.match(m.value):
                    cid = m.value
            elif k == b"user-agent" and not agent:
                agent = v
        if cid is None:
            new = True
            if agent.startswith(b"Mozilla/"):
                cid = secrets.token_urlsafe(18)
            else:
                cid = self._derived(scope, agent)
        scope.setdefault("state", {})["client_id"] = cid

        csp = _DOCS_CSP if scope["path"] in _DOCS_PATHS else None

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                headers.append((b"x-content-type-options", b"nosniff"))
                if csp is not None:
                    headers.append((b"content-security-policy", csp))
                if new:
                    headers.append(
                        (
                            b"set-cookie",
                            f"{CLIENT_COOKIE}={cid}; Path=/; HttpOnly; SameSite=Lax; "
                            f"Max-Age=31536000".encode(),
                        )
                    )
                message["headers"] = headers
            await send(message)

        await self.app(scope, receive, send_with_cookie)


class BodyLimitMiddleware:
    """Refuse a request body over its limit with 413, before the app parses any of it, and
    one that does not arrive within ``timeout_s`` with 408.

    A declared ``Content-Length`` over the limit is refused at once; a body without one is
    read up to the limit and refused as soon as it goes over, then replayed to the app.

    Args:
        app: the ASGI app.
        default: limit in bytes for every path not in ``per_path``.
        per_path: path -> limit (the image upload gets its 10 MB plus multipart overhead).
    """

    def __init__(
        self,
        app: ASGIApp,
        default: int,
        per_path: dict[str, int] | None = None,
        timeout_s: float | None = None,
    ):
        self.app = app
        self.default = default
        self.per_path = per_path or {}
        self.timeout_s = timeout_s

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
        # the whole body must arrive within timeout_s (a declared body that never comes
        # would hold the connection forever)
        with anyio.move_on_after(self.timeout_s) as late:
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
        if late.cancelled_caught:
            await _refuse(send, 408, f"the request body did not arrive within {self.timeout_s:g} s")
            return
        replay = [{"type": "http.request", "body": b"".join(chunks), "more_body": False}]

        async def replay_receive() -> Message:
            if replay:
                return replay.pop()
            return await receive()

        await self.app(scope, replay_receive, send)


async def _refuse(
    send: Send, status: int, detail: str, extra: list[tuple[bytes, bytes]] | None = None
) -> None:
    headers = [(b"content-type", b"application/json"), (b"connection", b"close"), *(extra or [])]
    await _respond(send, status, headers, json.dumps({"detail": detail}).encode())


async def _respond(
    send: Send, status: int, headers: list[tuple[bytes, bytes]], body: bytes
) -> None:
    """Answer with ``body`` (its Content-Length added to ``headers``)."""
    headers = [*headers, (b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
