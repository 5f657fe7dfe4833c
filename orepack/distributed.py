"""Ray, the optional engine behind ``--ray``: connecting, splitting seeds, merging in order.

``orepack evaluate|train|reproduce --ray [ADDRESS]`` run the same library code as without the
flag, in Ray tasks and actors (docs/scaling.md). ``ADDRESS`` absent: a local Ray instance is
started for the command and stopped after it; ``auto`` or ``ray://host:port`` (or
``host:port``): an existing cluster, whose nodes have the same orepack installed.

Ray stays an optional extra (``pip install -c constraints.txt -e '.[ray]'``): this module
imports it only inside the functions, and without it ``--ray`` fails with one line.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from .errors import OrepackError

__all__ = [
    "INSTALL_HINT",
    "require_ray",
    "ray_session",
    "split_seeds",
    "cluster_cpus",
    "evaluate_ray",
]

INSTALL_HINT = (
    "pip install 'ray[default]>=2.9' (in a clone of orepack: "
    "pip install -c constraints.txt -e '.[ray]')"
)

_ADDRESS = re.compile(r"^(auto|local|ray://[\w.\-]+:\d+|[\w.\-]+:\d+)$")


def require_ray() -> Any:
    """The ``ray`` module.

    Raises:
        OrepackError: Ray is not installed (the message says how to install it).
    """
    try:
        import ray
    except ImportError:
        raise OrepackError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


@contextmanager
def ray_session(address: str | None = None, num_cpus: int | None = None) -> Iterator[Any]:
    """Connect to Ray for the duration of a command.

    Args:
        address: ``None`` (start a local Ray instance, stopped on exit), ``auto``,
            ``ray://host:port`` or ``host:port`` (an existing cluster, left running).
            When this process is already connected (a test's cluster, a notebook), that
            connection is used and left open.
        num_cpus: CPUs of a local instance (default: all of this machine's).

    Yields:
        The ``ray`` module.

    Raises:
        OrepackError: Ray missing, a malformed address, or a cluster that cannot be reached.
    """
    ray = require_ray()
    if address is not None and not _ADDRESS.match(address):
        raise OrepackError(
            f"--ray {address!r}: not a Ray address (use auto, ray://HOST:PORT or HOST:PORT)"
        )
    if ray.is_initialized():
        yield ray
        return
    kw: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    if address in (None, "local"):
        kw.update(num_cpus=num_cpus, include_dashboard=False)
    else:
        kw["address"] = address
    try:
        ray.init(**kw)
    except (ConnectionError, RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise OrepackError(f"--ray {address or ''}: cannot connect to Ray: {first}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus() -> int:
    """CPUs of the connected Ray cluster (at least 1)."""
    ray = require_ray()
    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def split_seeds(first: int, count: int, parts: int) -> list[range]:
    """Split the seeds ``first .. first+count-1`` into at most ``parts`` contiguous chunks.

    Chunk sizes differ by at most one, the chunks are in seed order and none is empty, so
    concatenating per-chunk results gives the per-seed results of one sequential run.
    """
    if count <= 0:
        return []
    parts = max(1, min(int(parts), int(count)))
    base, extra = divmod(count, parts)
    out, start = [], first
    for k in range(parts):
        n = base + (1 if k < extra else 0)
        out.append(range(start, start + n))
        start += n
    return out


def gather_in_order(refs: Sequence[Any], what: str) -> list[Any]:
    """``ray.get`` of ``refs`` in their order; a failed task becomes one clear error.

    Raises:
        OrepackError: a task raised (its own OrepackError message is kept) or its worker died.
    """
    ray = require_ray()
    try:
        return list(ray.get(list(refs)))
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, OrepackError):
            raise OrepackError(str(cause)) from None
        raise OrepackError(f"{what}: a Ray task failed: {_first_line(e)}") from None
    except ray.exceptions.RayError as e:
        raise OrepackError(f"{what}: a Ray worker was lost: {_first_line(e)}") from None


def _first_line(e: BaseException) -> str:
    s = str(e).strip()
    return s.splitlines()[-1] if s else type(e).__name__


def _evaluate_chunk(kw: dict, seeds: range) -> tuple[list[dict], list[float]]:
    """One Ray task of :func:`evaluate_ray`: the episodes of ``seeds`` (one thread)."""
    import torch

    from .evaluate import episode_runs

    torch.set_num_threads(1)
    runs, _, _, ms = episode_runs(seeds=seeds, **kw)
    return runs, ms


def evaluate_ray(
    policy: str,
    library: str = "library1",
    instance: str | None = None,
    bin: str | tuple[int, int] | None = None,
    mode: str = "op1s",
    episodes: int = 100,
    seed: int = 0,
    address: str | None = None,
    chunks: int | None = None,
    notice: Callable[[str], None] | None = None,
    search: int = 0,
    search_options: dict | None = None,
) -> dict:
    """:func:`orepack.evaluate.evaluate` with the seeds split over Ray tasks.

    The episodes are the same (episode ``i``: seed ``seed + i``) and are merged in seed
    order, so the result is the one of ``evaluate`` except the measured decision times.

    Args:
        policy: a policy name or a checkpoint path (readable on every node).
        address: see :func:`ray_session`.
        chunks: tasks to split the seeds into (default: the cluster's CPUs).
        Other arguments: as :func:`orepack.evaluate.evaluate`.

    Raises:
        OrepackError: bad input (checked here before any task starts) or a failed task.
    """
    from .evaluate import episode_runs, summarize_runs

    kw = dict(
        policy=policy,
        library=library,
        instance=instance,
        bin=bin,
        mode=mode,
        search=search,
        search_options=search_options,
    )
    # resolve everything once here: bad input fails fast with its one line, and the notices
    # (which default checkpoint a policy uses) are printed once, not once per task
    _, eng, pol, _ = episode_runs(seeds=range(0), notice=notice, **kw)
    with ray_session(address) as ray:
        task = ray.remote(num_cpus=1)(_evaluate_chunk)
        parts = split_seeds(seed, episodes, chunks or cluster_cpus())
        done = gather_in_order([task.remote(kw, c) for c in parts], "evaluate")
    runs = [r for chunk, _ in done for r in chunk]
    ms = [t for _, times in done for t in times]
    return summarize_runs(runs, ms, policy, pol, eng, mode, seed)
