"""Policy decisions in worker processes.

Why: the lab's stepping threads share one GIL. A default-agent step is ~60 % decision
(candidate expansion, after-state features, the network) and most of that holds the GIL, so
with every decision in the lab's own process 20 clients got 0.67x of what two cores allow
and a p99 over 250 ms (docs/lab.md, "Throughput"). Here each policy lives in one of
``settings.policy_workers`` processes; the lab process keeps the env, the HTTP stack and the
JSON, and a stepping thread waits for its decision with the GIL released.

* :class:`PolicyPool` starts the processes (``spawn``: no fork of a process with threads and
  an event loop) and places each new policy on the worker holding the fewest. A policy stays
  on its worker for its whole life (policies keep per-episode state: search RNG, memory).
* :class:`RemotePolicy` is the lab's handle: it has the :class:`orepack.policies.Policy`
  interface (``reset``, ``decide``, ``name``, ``modes``, ``notes``), so
  :class:`app.sessions.Session` does not know where its policy runs.
* One request at a time per worker (a worker decides one thing at a time anyway); the
  handle of a policy dropped by the lab (session evicted or deleted) queues its id, and the
  next request to that worker carries it, so nothing is freed from a garbage-collector hook.
* A worker that dies (killed, out of memory) or overruns ``timeout_s`` is replaced; the
  policies it held are rebuilt on the next call (same setup, reset to the session's seed),
  and that call answers 503 only if the rebuilt policy fails too.
* The CPU time a decision took in its worker is added to the calling thread's count
  (:func:`remote_cpu`), so the cost-based scheduling of large bins (``app/deps.blocking``)
  sees it.
"""

from __future__ import annotations

import collections
import itertools
import logging
import multiprocessing as mp
import threading
import time
from typing import Any

from orepack.errors import OrepackError

from .errors import Unavailable

__all__ = ["PolicyPool", "RemotePolicy", "remote_cpu"]

log = logging.getLogger("orepack.lab")

_local = threading.local()


def remote_cpu() -> float:
    """CPU seconds this thread's remote calls have cost in the workers so far."""
    return getattr(_local, "cpu", 0.0)


# ---------------------------------------------------------------------------- worker side


def _serve(conn, torch_threads: int) -> None:
    """A worker's loop: ``(op, pid, args, drops)`` in, ``(ok, value, cpu_s)`` out."""
    import torch

    from orepack.policies import make_policy

    torch.set_num_threads(torch_threads)
    policies: dict[int, Any] = {}
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        op, pid, args, drops = msg
        for d in drops:
            policies.pop(d, None)
        c = time.process_time()
        try:
            if op == "make":
                kw = dict(args)
                pol = make_policy(kw.pop("name"), **kw)
                policies[pid] = pol
                value: Any = {
                    "name": pol.name,
                    "modes": tuple(pol.modes),
                    "notes": list(getattr(pol, "notes", ())),
                }
            elif op == "ping":
                value = len(policies)
            else:
                value = getattr(policies[pid], op)(*args)
            out = (True, value)
        except Exception as e:  # sent back and raised in the lab (same type where it pickles)
            out = (False, e)
        try:
            conn.send((*out, time.process_time() - c))
        except Exception as e:  # an unpicklable answer or exception
            conn.send((False, OrepackError(f"policy worker: {e.__class__.__name__}: {e}"), 0.0))


# ---------------------------------------------------------------------------- lab side


class _Worker:
    def __init__(self, ctx, index: int, torch_threads: int):
        self.ctx, self.index, self.torch_threads = ctx, index, torch_threads
        self.lock = threading.Lock()
        self.drops: collections.deque[int] = collections.deque()
        self.held = 0  # live policies placed here
        self.generation = 0
        self._spawn()

    def _spawn(self) -> None:
        self.conn, child = self.ctx.Pipe()
        self.proc = self.ctx.Process(
            target=_serve,
            args=(child, self.torch_threads),
            name=f"orepack-policy-{self.index}",
            daemon=True,
        )
        self.proc.start()
        child.close()
        self.generation += 1
        self.drops.clear()

    def call(self, op: str, pid: int, args: Any, timeout: float) -> tuple[bool, Any, float]:
        """One request, answered (``ok, value, cpu``); the caller holds :attr:`lock`.

        Raises:
            _WorkerLost: the process died or overran ``timeout`` (it is replaced).
        """
        drops = []
        while self.drops:
            drops.append(self.drops.popleft())
        try:
            self.conn.send((op, pid, args, drops))
            if not self.conn.poll(timeout):
                raise _WorkerLost(f"no answer within {timeout:.0f} s")
            return self.conn.recv()
        except (EOFError, OSError) as e:  # BrokenPipeError is an OSError
            raise _WorkerLost(f"the process stopped ({e.__class__.__name__})") from None

    def replace(self, why: str) -> None:
        log.warning("policy worker %d replaced: %s", self.index, why)
        self.stop(wait=0.5)
        self._spawn()

    def stop(self, wait: float = 2.0) -> None:
        try:
            self.conn.send(None)
        except Exception:
            pass
        self.proc.join(wait)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(wait)
        self.conn.close()


class _WorkerLost(Exception):
    pass


class PolicyPool:
    """``n`` policy worker processes (module docstring).

    Args:
        n: processes (at least 1).
        torch_threads: torch's intra-op threads in each.
        timeout_s: a call not answered within this long replaces its worker.
    """

    def __init__(self, n: int, torch_threads: int = 1, timeout_s: float = 120.0):
        if n < 1:
            raise ValueError("a policy pool needs at least one worker")
        ctx = mp.get_context("spawn")
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)
        self._place = threading.Lock()
        self.workers = [_Worker(ctx, i, torch_threads) for i in range(n)]

    def __len__(self) -> int:
        return len(self.workers)

    def make(self, name: str, **kwargs: Any) -> RemotePolicy:
        """A policy built by :func:`orepack.policies.make_policy` ``(name, **kwargs)`` on the
        worker holding the fewest (its errors raised here, as :func:`make_policy` raises
        them)."""
        with self._place:
            w = min(self.workers, key=lambda w: w.held)
            w.held += 1
        try:
            return RemotePolicy(self, w, next(self._ids), {"name": name, **kwargs})
        except BaseException:
            with self._place:
                w.held -= 1
            raise

    def ping(self) -> list[int]:
        """Policies held by each worker (waits until every worker answers: a started pool)."""
        return [self._request(w, "ping", 0, (), None) for w in self.workers]

    def _request(self, w: _Worker, op: str, pid: int, args: Any, owner: RemotePolicy | None) -> Any:
        """``op`` on worker ``w``. ``owner``: the policy the call is for; when its worker was
        replaced since it was built (or is replaced by this call), it is rebuilt there first
        and the call retried once."""
        with w.lock:
            for attempt in (0, 1):
                try:
                    if owner is not None and owner._gen != w.generation:
                        owner._rebuild(w)
                    ok, value, cpu = w.call(op, pid, args, self.timeout_s)
                    break
                except _WorkerLost as e:
                    w.replace(str(e))
                    if attempt:
                        raise Unavailable(
                            f"the policy worker stopped twice on this request ({e}); "
                            "try again or start a new session"
                        ) from None
            _local.cpu = remote_cpu() + cpu
            if not ok:
                raise value
            return value

    def close(self) -> None:
        for w in self.workers:
            with w.lock:
                w.stop()


class RemotePolicy:
    """A policy living in a :class:`PolicyPool` worker (module docstring)."""

    def __init__(self, pool: PolicyPool, worker: _Worker, pid: int, spec: dict[str, Any]):
        self._pool, self._w, self._pid, self._spec = pool, worker, pid, spec
        self._seed: int | None = None
        meta = pool._request(worker, "make", pid, spec, None)
        self._gen = worker.generation
        self.name: str = meta["name"]
        self.modes: tuple[str, ...] = meta["modes"]
        self.notes: list[str] = meta["notes"]
        self._live = True

    def _rebuild(self, w: _Worker) -> None:
        """Re-create this policy on a replaced worker (the caller holds ``w.lock``)."""
        for op, args in (("make", self._spec), ("reset", (self._seed,))):
            ok, value, _ = w.call(op, self._pid, args, self._pool.timeout_s)
            if not ok:
                raise value
        self._gen = w.generation
        log.warning("policy %s rebuilt on a new worker (reset to seed %s)", self.name, self._seed)

    def _call(self, op: str, *args: Any) -> Any:
        return self._pool._request(self._w, op, self._pid, args, self)

    @property
    def worker(self) -> int:
        """Index of the worker process it lives in (its sessions step on that worker's
        limiter, :meth:`app.lab.Lab.limiter_for`)."""
        return self._w.index

    def reset(self, seed: int | None = None) -> None:
        self._seed = seed
        self._call("reset", seed)

    def decide(self, obs, info):
        return self._call("decide", obs, info)

    def __del__(self):
        # no lock here (a collector may run this in any thread): the next request to the
        # worker takes the id along
        if getattr(self, "_live", False):
            self._live = False
            self._w.drops.append(self._pid)
            self._w.held -= 1  # a placement hint: a lost update only skews the balance
