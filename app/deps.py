"""Dependencies of the routes, as ``Annotated`` aliases (tests override them)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Annotated, Any

import anyio
import numpy as np
import orjson
from fastapi import Depends, Request, Response

from .lab import Lab
from .policy_workers import remote_cpu

__all__ = [
    "LabDep",
    "ClientDep",
    "AddressDep",
    "get_lab",
    "get_client",
    "get_address",
    "fast_json",
    "blocking",
]


# Both are async so that FastAPI does not send each request through its thread pool twice
# just to read two attributes.
async def get_lab(request: Request) -> Lab:
    return request.app.state.lab


async def get_client(request: Request) -> str:
    """The id of the client making the request (cookie ``orepack_client`` or header
    ``X-Orepack-Client``; see :class:`app.middleware.ClientIdMiddleware`)."""
    return request.scope["state"]["client_id"]


async def get_address(request: Request) -> str | None:
    """The network address the request came from (quotas per address: client ids rotated
    from one address share its quota)."""
    c = request.scope.get("client")
    return str(c[0]) if c else None


LabDep = Annotated[Lab, Depends(get_lab)]
ClientDep = Annotated[str, Depends(get_client)]
AddressDep = Annotated[str | None, Depends(get_address)]


async def blocking(
    lab: Lab,
    fn: Callable[..., Any],
    *args: Any,
    bin_size: tuple[int, int] | None = None,
    large: bool = False,
    worker: int | None = None,
) -> Any:
    """Run CPU-bound work (an env step, a policy decision) on a worker thread, at most
    ``settings.step_workers`` at a time, first come first served. With 2 cores and the GIL,
    a few workers give the same throughput as FastAPI's 40 threads with a shorter tail.
    ``worker``: the policy worker process the work's session decides in; it then queues on
    that worker's own limiter (:meth:`Lab.limiter_for`).

    Work on a large bin (``bin_size`` of at least ``settings.large_bin_cells`` cells) is
    scheduled by its cost instead: it waits for its own limiter (never taking the workers
    small sessions need), and after it ran its limiter stays held for a cool-down, so big
    bins take at most ``settings.large_bin_duty`` of one core (measured as the worker's CPU
    time) and small sessions keep their latency beside them. ``large``: schedule it so
    whatever ``bin_size`` (a big photo)."""
    t_in = time.perf_counter()
    cpu: list[float] = []

    def timed() -> Any:
        # CPU of this thread and of the policy workers it waited for
        t, c = time.perf_counter(), time.thread_time() + remote_cpu()
        try:
            out = fn(*args)
        finally:
            cpu.append(time.thread_time() + remote_cpu() - c)
        if isinstance(out, Response):
            # how long the work itself took and how long it waited for a worker
            out.headers["Server-Timing"] = (
                f"work;dur={1000 * (time.perf_counter() - t):.2f}, "
                f"queue;dur={1000 * (t - t_in):.2f}"
            )
        return out

    limiter = lab.large_limiter if large else lab.limiter_for(bin_size, worker)
    if limiter is not lab.large_limiter:
        return await anyio.to_thread.run_sync(timed, limiter=limiter)
    token = object()
    await limiter.acquire_on_behalf_of(token)
    try:
        return await anyio.to_thread.run_sync(timed)
    finally:
        duty = lab.settings.large_bin_duty
        pause = (cpu[0] if cpu else 0.0) * (1.0 / duty - 1.0)
        asyncio.get_running_loop().call_later(pause, limiter.release_on_behalf_of, token)


def _numpy_fallback(o: Any) -> Any:
    """What orjson leaves to us: non-contiguous arrays and numpy types it does not write."""
    if isinstance(o, np.ndarray | np.generic):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def fast_json(content: Any, status_code: int = 200) -> Response:
    """A JSON response encoded with orjson directly: the states are plain lists and numbers,
    FastAPI's generic ``jsonable_encoder`` walks every NFM value (about 15x slower; it
    dominated the step latency under load), and ``json.dumps`` of the lists is 10x slower
    than orjson on a 20x20 state (``benchmarks/bench_state_json.py``). NaN and infinities
    become null."""
    return Response(
        orjson.dumps(
            content,
            option=orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY,
            default=_numpy_fallback,
        ),
        status_code=status_code,
        media_type="application/json",
    )
