"""Boards (an env and its policy) in worker processes.

Why: the lab's stepping threads share one GIL, and a default-agent step (the env step, then
the policy's decision for the next ore) holds it most of the time: with every decision in
the lab's own process 20 clients got 0.67x of what two cores allow; with the decisions alone
in workers the lab process still took 2.0-2.2 ms of CPU a step under its one lock (the env
step, HTTP, the JSON) and the lab 0.72-0.73 of the cores; with the boards in the workers
0.8-0.9 ms and 0.82-0.84 (docs/lab.md, "Measured": ``benchmarks/bench_lab_load.py``). Here
each policy's board (:class:`app.boards.Board`) lives in one of ``settings.policy_workers``
processes; the lab process keeps the HTTP stack, the sessions' bookkeeping and the JSON,
and a stepping thread waits for its board with the GIL released.

* :class:`PolicyPool` starts the processes (``spawn``: no fork of a process with threads and
  an event loop) and places each new board on the worker holding the fewest; boards of big
  bins (``settings.large_bin_cells``) go to a worker of their own, so a small board never
  waits in a pipe behind a big bin's step (their CPU is capped by the big-bin cool-down). A
  board stays on its worker for its whole life (its env, and its policy's per-episode
  state: search RNG, memory).
* :class:`RemoteBoard` is the lab's handle: it has :class:`app.boards.Board`'s interface
  (``reset``, ``step``, ``decides``, ``bin_size``, ``pool_ids``), so
  :class:`app.sessions.Session` does not know where its board runs. A step sends the action
  and gets the :class:`app.boards.Snapshot` back (the env step and the next decision in one
  round trip).
* Requests to a worker are pipelined (:class:`_Worker`): a worker computes one at a time,
  in the order they were sent, and finds the next one waiting. The handle of a board
  dropped by the lab (session evicted or deleted) queues its id, and the next request to
  that worker carries it, so nothing is freed from a garbage-collector hook.
* A worker that dies (killed, out of memory) or overruns ``timeout_s`` is replaced; the
  boards it held are rebuilt on the next call: the same setup, the episode's seed and every
  action played so far replayed (the same board; the policy's per-episode memory starts
  again there), and that call answers 503 only if the rebuilt board fails too.
* The CPU time a call took in its worker is added to the calling thread's count
  (:func:`remote_cpu`), so the cost-based scheduling of large bins (``app/deps.blocking``)
  sees it.

Why this file is long: the worker processes, their pipe protocol and the proxies the lab calls
(a board, a background job, an analysis) are the two ends of one protocol; split, the message
format would live in two places.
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

__all__ = ["PolicyPool", "RemoteBoard", "BackgroundWorker", "RemoteAnalysis", "remote_cpu"]

log = logging.getLogger("orepack.lab")

_local = threading.local()


def remote_cpu() -> float:
    """CPU seconds this thread's remote calls have cost in the workers so far."""
    return getattr(_local, "cpu", 0.0)


# ---------------------------------------------------------------------------- worker side


def _serve(conn, torch_threads: int, nice: int = 0) -> None:
    """A worker's loop: ``(op, bid, args, drops)`` in, ``(ok, value, cpu_s)`` out. ``nice``:
    the process's CPU priority is lowered by that much first, before its imports (a
    background worker: its start-up takes no CPU from the lab either)."""
    import os

    if nice:
        os.nice(nice)
    import torch

    from orepack.policies import make_policy

    from .boards import Board

    torch.set_num_threads(torch_threads)
    # the compiled playouts of the agent's search (the lab's default player): loaded from
    # numba's disk cache now (0.3 s; the first process on a machine compiles, 3 s), not on
    # a player's first move
    from orepack.fastplay import warm_up

    warm_up()
    boards: dict[int, Board] = {}
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:  # the lab stops: no interpreter teardown (torch's takes 0.4-1 s)
            os._exit(0)
        op, bid, args, drops = msg
        for d in drops:
            boards.pop(d, None)
        c = time.process_time()
        try:
            if op == "make":
                env_args, name, kw = args
                board = Board(*env_args, make_policy(name, **kw))
                boards[bid] = board
                value: Any = board.meta()
            elif op == "analysis":  # a finished game's analysis (BackgroundWorker)
                from orepack.analysis import GameAnalysis

                boards[bid] = GameAnalysis(*args)
                value = boards[bid].total
            elif op == "ping":
                value = len(boards)
            else:
                value = getattr(boards[bid], op)(*args)
            out = (True, value)
        except Exception as e:  # sent back and raised in the lab (same type where it pickles)
            out = (False, e)
        try:
            conn.send((*out, time.process_time() - c))
        except Exception as e:  # an unpicklable answer or exception
            conn.send((False, OrepackError(f"policy worker: {e.__class__.__name__}: {e}"), 0.0))


# ---------------------------------------------------------------------------- lab side


class _Call:
    """One request in flight: its answer (``ok, value, cpu``) or why it was lost."""

    __slots__ = ("done", "answer", "lost")

    def __init__(self):
        self.done = threading.Event()
        self.answer: tuple[bool, Any, float] | None = None
        self.lost: str | None = None


class _Worker:
    """One worker process and its pipe. Requests are pipelined: a caller sends under
    :attr:`send_lock` and waits for its own answer, which a reader thread hands out in the
    order the requests were sent (the worker answers them in that order), so the worker
    finds its next request waiting when it ends one, instead of idling until the lab's
    next thread gets the interpreter lock to send it."""

    def __init__(self, ctx, index: int, torch_threads: int, nice: int = 0, name: str = "policy"):
        self.ctx, self.index, self.torch_threads = ctx, index, torch_threads
        self.nice, self.name = nice, name
        self.send_lock = threading.Lock()  # sending, and replacing the process
        self.drops: collections.deque[int] = collections.deque()
        self.held = 0  # live boards placed here
        self.generation = 0
        self._spawn()

    def _spawn(self) -> None:
        """Start a process (the caller holds :attr:`send_lock`, or it is the first)."""
        self.conn, child = self.ctx.Pipe()
        self.proc = self.ctx.Process(
            target=_serve,
            args=(child, self.torch_threads, self.nice),
            name=f"orepack-{self.name}-{self.index}",
            daemon=True,
        )
        self.proc.start()
        child.close()
        self.generation += 1
        self.drops.clear()
        self.pending: collections.deque[_Call] = collections.deque()
        threading.Thread(
            target=self._read,
            args=(self.conn, self.pending),
            name=f"orepack-{self.name}-{self.index}-reader",
            daemon=True,
        ).start()

    @staticmethod
    def _read(conn, pending: collections.deque[_Call]) -> None:
        """Hand each answer to the oldest request of this process; when the process is
        gone, every request still waiting is lost."""
        why = "the process stopped"
        while True:
            try:
                answer = conn.recv()
            except (EOFError, OSError) as e:
                why = f"the process stopped ({e.__class__.__name__})"
                break
            try:
                call = pending.popleft()
            except IndexError:  # an answer nobody asked for: the pipe is out of step
                why = "an answer out of order"
                break
            call.answer = answer
            call.done.set()
        while pending:
            call = pending.popleft()
            call.lost = why
            call.done.set()

    def call(
        self, op: str, bid: int, args: Any, timeout: float, generation: int | None = None
    ) -> tuple[bool, Any, float]:
        """One request, answered (``ok, value, cpu``). ``generation``: the process the
        request is for (a board lives in one); sent to a newer one it is lost instead.

        Raises:
            _WorkerLost: the process died, overran ``timeout``, or is not ``generation``
                (replace it with :meth:`replace` and the generation it carries).
        """
        call = _Call()
        with self.send_lock:
            gen = self.generation
            if generation is not None and generation != gen:
                raise _WorkerLost("replaced since", generation)
            drops = []
            while self.drops:
                drops.append(self.drops.popleft())
            self.pending.append(call)
            try:
                self.conn.send((op, bid, args, drops))
            except (OSError, ValueError) as e:  # BrokenPipeError is an OSError
                raise _WorkerLost(f"the process stopped ({e.__class__.__name__})", gen) from None
        if not call.done.wait(timeout):
            raise _WorkerLost(f"no answer within {timeout:.0f} s", gen)
        if call.lost is not None:
            raise _WorkerLost(call.lost, gen)
        assert call.answer is not None
        return call.answer

    def replace(self, why: str, generation: int) -> None:
        """Replace the process if it is still ``generation`` (the first caller that lost it
        does; the others find it replaced)."""
        with self.send_lock:
            if self.generation != generation:
                return
            log.warning("%s worker %d replaced: %s", self.name, self.index, why)
            self._stop(wait=0.5)
            self._spawn()

    def stop(self, wait: float = 2.0) -> None:
        with self.send_lock:
            self._stop(wait)

    def ask_stop(self) -> None:
        """Tell the process to end without waiting for it (:meth:`PolicyPool.close` asks all,
        then waits for each, so they end together)."""
        with self.send_lock:
            try:
                self.conn.send(None)
            except Exception:
                pass

    def _stop(self, wait: float) -> None:
        try:
            self.conn.send(None)
        except Exception:
            pass
        self.proc.join(wait)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(wait)
        self.conn.close()  # the reader ends; what it still waited for is lost


class _WorkerLost(Exception):
    def __init__(self, why: str, generation: int):
        super().__init__(why)
        self.generation = generation


class PolicyPool:
    """``n`` policy worker processes (module docstring).

    Args:
        n: processes (at least 1).
        torch_threads: torch's intra-op threads in each.
        timeout_s: a call not answered within this long replaces its worker.
    """

    def __init__(
        self, n: int, torch_threads: int = 1, timeout_s: float = 120.0, large_workers: int = 0
    ):
        if n < 1:
            raise ValueError("a policy pool needs at least one worker")
        ctx = mp.get_context("spawn")
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)
        self._place = threading.Lock()
        self.workers = [_Worker(ctx, i, torch_threads) for i in range(n + large_workers)]
        # big bins' boards on workers of their own: a 512x512 step holds its worker for a
        # third of a second, and the small boards queued behind it would wait that long
        self.regular, self.large = self.workers[:n], self.workers[n:] or self.workers[:n]

    def __len__(self) -> int:
        return len(self.regular)

    def board(
        self, env_args: tuple[Any, ...], name: str, *, large: bool = False, **kwargs: Any
    ) -> RemoteBoard:
        """A board ``Board(*env_args, make_policy(name, **kwargs))`` (:class:`app.boards.Board`,
        :func:`orepack.policies.make_policy`) on the worker holding the fewest (``large``: of
        the big bins' workers); its errors are raised here, as those calls raise them."""
        with self._place:
            w = min(self.large if large else self.regular, key=lambda w: w.held)
            w.held += 1
        try:
            return RemoteBoard(self, w, next(self._ids), (tuple(env_args), name, kwargs))
        except BaseException:
            with self._place:
                w.held -= 1
            raise

    def ping(self) -> list[int]:
        """Boards held by each worker (waits until every worker answers: a started pool)."""
        return [self._request(w, "ping", 0, (), None) for w in self.workers]

    def _request(self, w: _Worker, op: str, bid: int, args: Any, owner: RemoteBoard | None) -> Any:
        """``op`` on worker ``w``. ``owner``: the board the call is for; when its worker was
        replaced since it was built (or is replaced by this call), it is rebuilt there first
        and the call retried once."""
        for attempt in (0, 1):
            try:
                gen = None
                if owner is not None:
                    if owner._gen != w.generation:
                        owner._rebuild(w)
                    gen = owner._gen
                ok, value, cpu = w.call(op, bid, args, self.timeout_s, gen)
                break
            except _WorkerLost as e:
                w.replace(str(e), e.generation)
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
            w.ask_stop()
        for w in self.workers:
            w.stop()


class RemoteBoard:
    """A board living in a :class:`PolicyPool` worker (module docstring)."""

    decides = True  # only boards with a policy are built in workers

    def __init__(self, pool: PolicyPool, worker: _Worker, bid: int, spec: tuple[Any, ...]):
        self._pool, self._w, self._bid, self._spec = pool, worker, bid, spec
        self._seed: int | None = None
        self._actions: list[int] = []  # played since the last reset (a rebuild replays them)
        self._gen = 0  # not built yet: the first request builds it (as a rebuild does)
        self._built = False
        meta = pool._request(worker, "meta", bid, (), self)
        self.bin_size: tuple[int, int] = tuple(meta["bin_size"])
        self.pool_ids: list[str] = meta["pool_ids"]
        self.name: str = meta["name"]
        self._live = True

    def _rebuild(self, w: _Worker) -> None:
        """Re-create this board on a replaced worker and replay its episode (its session's
        lock is held: nothing else is sent for this board meanwhile)."""
        gen = w.generation
        steps: list[tuple[str, Any]] = [("make", self._spec)]
        if self._seed is not None:
            steps.append(("replay", (self._seed, self._actions)))
        for op, args in steps:
            ok, value, _ = w.call(op, self._bid, args, self._pool.timeout_s, gen)
            if not ok:
                raise value
        self._gen = gen
        if not self._built:
            self._built = True
            return
        log.warning(
            "board of %s rebuilt on a new worker (seed %s, %d moves replayed)",
            self.name,
            self._seed,
            len(self._actions),
        )

    def _call(self, op: str, *args: Any) -> Any:
        return self._pool._request(self._w, op, self._bid, args, self)

    @property
    def worker(self) -> int:
        """Index of the worker process it lives in (its sessions step on that worker's
        limiter, :meth:`app.lab.Lab.limiter_for`)."""
        return self._w.index

    def reset(self, seed: int):
        snap = self._call("reset", seed)
        self._seed, self._actions = seed, []
        return snap

    def step(self, action: int):
        snap = self._call("step", action)
        self._actions.append(int(action))
        return snap

    def __del__(self):
        # no lock here (a collector may run this in any thread): the next request to the
        # worker takes the id along
        if getattr(self, "_live", False):
            self._live = False
            self._w.drops.append(self._bid)
            self._w.held -= 1  # a placement hint: a lost update only skews the balance


# ---------------------------------------------------------------------------- background work


class BackgroundWorker:
    """One worker process at a low CPU priority for the work nobody waits for move by move:
    the analyses of finished games (:mod:`app.analysis_jobs`). The kernel runs it only on
    CPU time the lab and its policy workers leave (``nice`` 19: a weight of 15 against a
    normal process's 1024), so the people's steps keep their latency however many analyses
    are queued, and the analysis takes no stepping thread and no interpreter lock of the lab
    process. Started on first use (the first analysis waits for its imports); a process that
    dies or overruns ``timeout_s`` is replaced and the call raises
    :class:`app.errors.Unavailable` (the caller starts its work again).

    Args:
        torch_threads: torch's intra-op threads in the process.
        nice: how much lower its priority is than the lab's (0..19).
        timeout_s: one call's answer may take this long (a starved process is slow, not
            stuck: a full machine gives it almost nothing).
    """

    def __init__(self, torch_threads: int = 1, nice: int = 19, timeout_s: float = 3600.0):
        self.torch_threads, self.nice, self.timeout_s = torch_threads, nice, timeout_s
        self._w: _Worker | None = None
        self._start = threading.Lock()
        self._ids = itertools.count(1)

    def _worker(self) -> _Worker:
        with self._start:
            if self._w is None:
                ctx = mp.get_context("spawn")
                self._w = _Worker(ctx, 0, self.torch_threads, self.nice, name="background")
            return self._w

    @property
    def pid(self) -> int | None:
        """The process id, once started."""
        return self._w.proc.pid if self._w is not None else None

    def call(self, op: str, bid: int, args: Any, generation: int | None = None) -> Any:
        """``op`` in the process (its answer or its exception).

        Raises:
            Unavailable: the process stopped or overran ``timeout_s`` (it is replaced), or
                was replaced since ``generation``."""
        w = self._worker()
        try:
            ok, value, _ = w.call(op, bid, args, self.timeout_s, generation)
        except _WorkerLost as e:
            w.replace(str(e), e.generation)
            raise Unavailable(f"the background worker stopped ({e}); try again") from None
        if not ok:
            raise value
        return value

    def analysis(self, *args: Any) -> RemoteAnalysis:
        """``orepack.analysis.GameAnalysis(*args)`` in the process."""
        return RemoteAnalysis(self, next(self._ids), args)

    def close(self) -> None:
        with self._start:
            if self._w is not None:
                self._w.stop()
                self._w = None


class RemoteAnalysis:
    """The handle of a :class:`orepack.analysis.GameAnalysis` living in a
    :class:`BackgroundWorker` (``step`` and ``result`` as there; ``finished`` counted here)."""

    def __init__(self, worker: BackgroundWorker, bid: int, args: tuple[Any, ...]):
        self._worker, self._bid = worker, bid
        self._gen = worker._worker().generation
        self.total: int = worker.call("analysis", bid, args, self._gen)
        self.at = 0

    @property
    def finished(self) -> bool:
        return self.at >= self.total

    def step(self, n: int = 1) -> list[dict[str, Any]]:
        out = self._worker.call("step", self._bid, (n,), self._gen)
        self.at += len(out)
        return out

    def result(self) -> dict[str, Any]:
        return self._worker.call("result", self._bid, (), self._gen)

    def __del__(self):
        w = getattr(self._worker, "_w", None) if hasattr(self, "_worker") else None
        if w is not None and w.generation == getattr(self, "_gen", None):
            w.drops.append(self._bid)  # freed with the next request to the process
