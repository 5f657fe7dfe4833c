"""The lab's FastAPI app (:func:`create_app`) and the ``orepack lab`` entry point
(:func:`run_lab`): uvicorn and a Viser server in one process, both on 127.0.0.1 by default."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import re
import socket
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from orepack.errors import OrepackError

from .errors import LabStartupError, error_response, status_of, validation_detail
from .settings import TOKEN_PATTERN, LabSettings

if TYPE_CHECKING:
    from fastapi import FastAPI

    from .lab import Lab

# FastAPI, torch and the library are imported inside the functions: ``orepack lab`` checks
# its ports first, so a taken port is reported in a fraction of a second, not after the
# imports (several seconds on a busy machine).

__all__ = ["create_app", "run_lab", "start_view", "bind_socket", "check_port_free"]

log = logging.getLogger("orepack.lab")


def create_app(settings: LabSettings | None = None, announce: bool = False) -> FastAPI:
    """Build the lab app. The light objects (libraries, user library) are read here, so a
    corrupt data file fails before serving; the heavy ones (policies, Viser, simulator,
    database) are created in the lifespan and stopped there.

    Args:
        settings: the lab's settings (default: ``LabSettings()`` from the environment).
        announce: print the addresses once the lab serves (``orepack lab`` does).

    Raises:
        OrepackError: a data file in ``settings.data_dir`` is malformed.
    """
    from fastapi import Request, Response
    from fastapi.exceptions import RequestValidationError
    from fastapi.staticfiles import StaticFiles
    from fastapi_offline import FastAPIOffline
    from starlette.concurrency import run_in_threadpool
    from starlette.exceptions import HTTPException as StarletteHTTPException

    from .lab import Lab
    from .middleware import AccessMiddleware, BodyLimitMiddleware, ClientIdMiddleware, access_of
    from .routers import analysis, games, meta, ores, pages, sessions, studies
    from .routers.pages import STATIC_DIR

    settings = settings or LabSettings()
    lab = Lab(settings)
    access = access_of(lab)  # the token (made here) and the Host/Origin rules

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        t = time.perf_counter()
        try:
            await run_in_threadpool(lab.start)
            if settings.viser:
                await run_in_threadpool(start_view, lab)
        except LabStartupError as e:
            app.state.startup_error = str(e)
            await run_in_threadpool(lab.stop)
            raise
        sweeper = asyncio.create_task(_sweep(lab))
        if announce:
            _announce(lab, time.perf_counter() - t)
        try:
            yield
        finally:
            sweeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await sweeper
            await run_in_threadpool(lab.stop)

    # FastAPIOffline: /docs (Swagger UI) and /redoc from assets bundled in a package, no CDN
    app = FastAPIOffline(
        static_url="/static/docs",
        favicon_url="/static/favicon.svg",
        title="orepack lab",
        version="0.1.0",
        summary="Inspect, step and play the ore-packing policies; draw and upload ores.",
        lifespan=lifespan,
    )
    app.state.lab = lab
    app.state.startup_error = None

    # One error shape for everything (app/errors.py): the library's errors, validation
    # errors (never echoing the input) and Starlette's own 404/405.
    @app.exception_handler(OrepackError)
    async def _bad_input(request: Request, exc: OrepackError) -> Response:
        return error_response(status_of(exc), str(exc))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> Response:
        detail, errors = validation_detail(list(exc.errors()))
        return error_response(422, detail, errors)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> Response:
        r = error_response(exc.status_code, exc.detail)
        for k, v in (exc.headers or {}).items():
            r.headers[k] = v
        if exc.status_code == 405:
            r.headers["Allow"] = _allowed_methods(request)
        return r

    for r in (meta.router, sessions.router, games.router, ores.router, pages.router):
        app.include_router(r)
    app.include_router(analysis.router)
    app.include_router(studies.router)
    _serve_patched_redoc(app)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    # Middleware runs outermost-last: the body limit sees the raw request first.
    app.add_middleware(ClientIdMiddleware)
    app.add_middleware(
        BodyLimitMiddleware,
        default=settings.max_body_bytes,
        per_path={"/api/ores/perceive": settings.max_upload_bytes + 64 * 1024},
        timeout_s=settings.request_timeout_s,
    )
    # outermost: a refused Host, Origin or missing token costs nothing else
    app.add_middleware(AccessMiddleware, access=access)
    return app


REDOC_CDN_LOGO = "https://cdn.redoc.ly/redoc/logo-mini.svg"


def _serve_patched_redoc(app: Any) -> None:
    """Serve fastapi-offline's ReDoc bundle with its attribution logo taken from the lab
    (``/static/favicon.svg``) instead of ReDoc's CDN: the docs' CSP (``img-src 'self'``)
    refused the CDN image and every visit to /redoc logged a CSP error. The route goes
    before the static mount that would serve the file unpatched."""
    from pathlib import Path

    import fastapi_offline
    from fastapi import Response
    from starlette.routing import Route

    src = Path(fastapi_offline.__file__).parent / "static" / "redoc.standalone.js"
    cache: dict[str, bytes] = {}

    async def redoc_js(request: Any) -> Response:
        if "js" not in cache:
            cache["js"] = src.read_bytes().replace(REDOC_CDN_LOGO.encode(), b"/static/favicon.svg")
        return Response(
            cache["js"],
            media_type="text/javascript",
            headers={"cache-control": "public, max-age=86400"},
        )

    app.router.routes.insert(
        0, Route("/static/docs/redoc.standalone.js", redoc_js, include_in_schema=False)
    )


def _allowed_methods(request: Any) -> str:
    """The ``Allow`` header of a 405: the documented methods of the most specific path
    template of the OpenAPI schema that matches the path (``/api/ores/perceive`` is POST,
    though ``/api/ores/{name}`` matches it too); Starlette lists only the first route's."""
    import re

    found: list[tuple[int, list[str]]] = []
    for template, ops in request.app.openapi().get("paths", {}).items():
        pattern = "^" + re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template)) + "$"
        if re.match(pattern, request.url.path):
            found.append((template.count("{"), [m.upper() for m in ops]))
    if not found:
        return ""
    fewest = min(n for n, _ in found)
    return ", ".join(sorted({m for n, ms in found if n == fewest for m in ms}))


def start_view(lab: Lab) -> None:
    """Start the Viser view of a started lab on ``settings.host:settings.viser_port`` and hand
    it to ``lab.viser`` (the lab stops it in :meth:`Lab.stop`).

    Raises:
        LabStartupError: the Viser port is taken.
    """
    from .view import LabViser

    view = LabViser(lab)
    view.start(lab.settings.host, lab.settings.viser_port)
    lab.viser = view


async def _sweep(lab: Lab) -> None:
    """Evict idle sessions now and then (also done on every create)."""
    from starlette.concurrency import run_in_threadpool

    period = max(0.5, min(60.0, lab.settings.session_idle_s / 4))
    while True:
        await asyncio.sleep(period)
        n = await run_in_threadpool(lab.sessions.evict_idle)
        if n:
            log.info("evicted %d idle sessions", n)


def _announce(lab: Lab, seconds: float) -> None:
    from .middleware import access_of

    s = lab.settings
    acc = access_of(lab)
    port = lab.bound_port or s.port
    wildcard = s.host in ("0.0.0.0", "::", "")
    hosts = ["127.0.0.1", socket.gethostname()] if wildcard else [s.host]
    q = f"?token={acc.token}" if acc.token else ""
    lines = [f"orepack lab ready in {seconds:.1f} s"]
    for i, h in enumerate(hosts):
        h = f"[{h}]" if ":" in h else h
        label = "pages and API " if i == 0 else "              "
        lines.append(f"  {label} http://{h}:{port}/{q}")
    lines.append("                 (API docs at /docs and /redoc)")
    if acc.token:
        lines.append(
            "  token          required: open the address above once (it sets a cookie), "
            "scripts send 'Authorization: Bearer TOKEN'"
        )
    if lab.viser is not None:
        h = hosts[-1]
        h = f"[{h}]" if ":" in h else h
        lines.append(f"  Viser view     http://{h}:{lab.viser.port}/   (also at /viser)")
    lines.append(f"  data           {s.data_dir.resolve()}   (leaderboard, user library)")
    if acc.warn_open:
        lines.append(
            f"  WARNING        --no-token on {s.host}: anyone who can reach port {port} "
            "may use this lab, its arm view and its user library"
        )
    print("\n".join(lines), file=sys.stderr, flush=True)


def bind_socket(host: str, port: int) -> socket.socket:
    """Bind and listen on ``host:port`` (handed to uvicorn, so no one can take the port
    between the check and the serving).

    Raises:
        LabStartupError: the port is taken or the address cannot be bound.
    """
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise LabStartupError(_bind_message(host, port, e, "--port")) from None
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock


def check_port_free(host: str, port: int, option: str = "--viser-port") -> None:
    """Refuse a taken port up front (Viser would silently move to the next one).

    Raises:
        LabStartupError: the port is taken.
    """
    if port == 0:
        return
    try:
        bind_socket(host, port).close()
    except LabStartupError as e:
        raise LabStartupError(str(e).replace("--port", option)) from None


def _bind_message(host: str, port: int, e: OSError, option: str) -> str:
    if e.errno == errno.EADDRINUSE:
        return (
            f"port {port} on {host} is already in use (another lab or program); "
            f"choose another with {option}"
        )
    if e.errno == errno.EACCES:
        return (
            f"no permission to bind port {port} on {host}; choose a port above 1024 with {option}"
        )
    return f"cannot bind {host}:{port} ({e.strerror or e}); check --host and {option}"


def run_lab(
    host: str = "127.0.0.1",
    port: int = 8000,
    viser_port: int = 8080,
    data_dir: str | Path | None = None,
    token: str | None = None,
    no_token: bool = False,
    allowed_hosts: list[str] | None = None,
) -> int:
    """Serve the lab until interrupted (what ``orepack lab`` runs).

    Args:
        host: address for both servers (loopback by default; any other address asks for a
            token unless ``no_token``).
        port: FastAPI port.
        viser_port: Viser port.
        data_dir: user library, leaderboard and checkpoints folder (default: the user's data
            folder, :func:`app.settings.default_data_dir`).
        token: the access token (default: a random one when ``host`` is not loopback).
        no_token: serve a non-loopback ``host`` without a token (a warning is printed).
        allowed_hosts: more ``Host`` names to answer to (``*``: any).

    Returns:
        0 after a clean stop, 2 when the lab could not start (a port taken: message printed).

    Raises:
        OrepackError: bad options or a corrupt data file (the CLI prints it, exit 2).
    """
    if port != 0 and port == viser_port:
        raise OrepackError(f"--port and --viser-port are both {port}; they must differ")
    if token is not None and no_token:
        raise OrepackError("--token and --no-token exclude each other")
    if token is not None and not re.match(TOKEN_PATTERN, token):
        raise OrepackError(
            "--token must be 8 to 256 characters, each a letter, a digit or one of . _ ~ -"
        )
    kw: dict = {"data_dir": Path(data_dir)} if data_dir else {}
    if token is not None:
        kw["token"] = token
    if no_token:
        kw["no_token"] = True
    if allowed_hosts:
        kw["allowed_hosts"] = list(allowed_hosts)
    try:
        settings = LabSettings(host=host, port=port, viser_port=viser_port, **kw)
    except ValidationError as e:  # an OREPACK_LAB_* variable (or an option) out of range
        err = e.errors()[0]
        field = ".".join(str(p) for p in err["loc"])
        raise OrepackError(f"setting {field} (OREPACK_LAB_{field.upper()}): {err['msg']}") from None
    sock = bind_socket(host, port)
    try:
        check_port_free(host, viser_port)
        import uvicorn

        from .timeouts import protocol_with_header_timeout

        app = create_app(settings, announce=True)
        app.state.lab.bound_port = sock.getsockname()[1]
        app.state.lab.access.ports.add(app.state.lab.bound_port)
        config = uvicorn.Config(
            app,
            log_level="warning",
            lifespan="on",
            timeout_graceful_shutdown=3,
            # half-sent request headers are dropped after settings.request_timeout_s
            http=protocol_with_header_timeout(settings.request_timeout_s, settings.http),
            loop=settings.loop,
        )
        server = uvicorn.Server(config)
        server.run(sockets=[sock])
    finally:
        sock.close()
    if app.state.startup_error:
        print(f"orepack lab: error: {app.state.startup_error}", file=sys.stderr)
        return 2
    if not server.started:
        print("orepack lab: error: the server did not start (see the log above)", file=sys.stderr)
        return 2
    return 0
