"""What one request may cost the lab, known before any work starts.

Every session, game board and Viser tab is charged its memory (the env and its state on the
bin, the policy's working memory during a decision, the JSON of its state) and checked for
the CPU time of one decision, by the policy and the bin: :func:`session_cost`. A setup over
``settings.max_request_bytes`` or ``settings.max_decision_s`` is refused with 413 before
anything is built, and the refusal says which limit and what would fit (:func:`check`). The
charge is what :class:`app.session_store.SessionStore` holds against the memory budget.

The coefficients are measured (``benchmarks/bench_policy_cost.py``: peak RSS growth of one
process building a session and taking decisions, CPU time per decision, one torch thread;
table in docs/lab.md) and rounded up: each predicts at least what was measured at every bin
measured. Photos are charged by their decoded size from the header (:func:`image_cost`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import TooLarge

__all__ = [
    "PolicyCost",
    "POLICY_COSTS",
    "Cost",
    "session_cost",
    "image_cost",
    "PHOTO_PIXEL_BYTES",
    "check",
    "SESSION_BASE_BYTES",
    "RESPONSE_CELL_BYTES",
]

SESSION_BASE_BYTES = 2 * 1024**2
"""Memory of one session apart from its bin: a learned model's weights (about 1.9 MB) and the
env's small arrays."""
RESPONSE_CELL_BYTES = 320
"""The JSON state of a session per bin cell while it is built: the NFM (4 values a cell) as
Python floats and as text."""


@dataclass(frozen=True)
class PolicyCost:
    """Memory and decision time of one policy as a function of the bin's cells ``C = L*W``
    and its candidates ``A = 4W``::

        bytes = cell_bytes * C + cand_cell_bytes * A * C + fixed_bytes
        ms    = ms + cell_us * C / 1e3 + cand_cell_ns * A * C / 1e6
    """

    cell_bytes: float = 1200.0
    cand_cell_bytes: float = 0.0
    fixed_bytes: float = 0.0
    ms: float = 1.0
    cell_us: float = 0.0
    cand_cell_ns: float = 0.0

    def bytes(self, L: int, W: int) -> float:
        C, A = L * W, 4 * W
        return self.cell_bytes * C + self.cand_cell_bytes * A * C + self.fixed_bytes

    def decision_ms(self, L: int, W: int) -> float:
        C, A = L * W, 4 * W
        return self.ms + self.cell_us * C / 1e3 + self.cand_cell_ns * A * C / 1e6


_MiB = 1024**2
POLICY_COSTS: dict[str, PolicyCost] = {
    # a person decides: only the env and its state
    "human": PolicyCost(ms=0.0),
    "random": PolicyCost(ms=1.0, cell_us=0.02),
    "bottom-left": PolicyCost(ms=1.0, cell_us=0.04),
    "greedy-contact": PolicyCost(ms=6.5, cell_us=0.2),
    "greedy-reward": PolicyCost(ms=6.5, cell_us=0.2),
    # every allowed after-state, built in chunks of Lookahead.CHUNK_CELLS cells
    "lookahead": PolicyCost(fixed_bytes=192 * _MiB, ms=30.0, cell_us=5.0, cand_cell_ns=250.0),
    "lookahead-contact": PolicyCost(cand_cell_bytes=15.0, ms=8.0, cell_us=1.0, cand_cell_ns=8.0),
    # the pool average of the next ore's terms (the pool of library1, 24 ores)
    "expectimax-contact": PolicyCost(cell_bytes=5500.0, ms=7.0, cell_us=3.0),
    "mwrl": PolicyCost(cell_bytes=1700.0, ms=5.0, cell_us=0.1),
    "ppo": PolicyCost(cell_bytes=1700.0, ms=5.0, cell_us=0.1),
    "agent": PolicyCost(cell_bytes=5000.0, ms=7.0, cell_us=5.0),
}
CHECKPOINT_COST = POLICY_COSTS["agent"]
"""A checkpoint file of the user folder: charged as the dearest learned policy."""
SEARCH_PER_CANDIDATE = PolicyCost(cell_bytes=700.0, ms=1.0, cell_us=4.5)
"""What the agent's decision-time search adds per searched candidate (8 futures played out
by the compiled engine, to the end up to 4 096 cells, 6 placements beyond): measured with
search 8 on S-20-1's small ores, the longest playouts (``benchmarks/bench_policy_cost.py
--policy agent --search 8``: 0.75 / 4.4 / 17.5 ms a candidate at 20x20 / 40x40 / 64x64,
0.3 at 96x96 where the playouts stop after 6 placements), rounded up to a line in the
cells. The torch engine's playouts before it cost 45 ms + 5.5 us a cell."""


def policy_cost(policy: str, search: int = 0) -> PolicyCost:
    """The cost coefficients of a policy (a name, a checkpoint file, ``human``), with the
    agent's search over its top ``search`` candidates added."""
    base = POLICY_COSTS.get(policy, CHECKPOINT_COST)
    if not search:
        return base
    s = SEARCH_PER_CANDIDATE
    return PolicyCost(
        cell_bytes=base.cell_bytes + search * s.cell_bytes,
        cand_cell_bytes=base.cand_cell_bytes,
        fixed_bytes=base.fixed_bytes,
        ms=base.ms + search * s.ms,
        cell_us=base.cell_us + search * s.cell_us,
        cand_cell_ns=base.cand_cell_ns,
    )


@dataclass(frozen=True)
class Cost:
    """What one session (or game board) is charged: ``bytes`` held against the memory
    budget while it lives, ``decision_ms`` of CPU per decision."""

    bytes: int
    decision_ms: float

    def __add__(self, other: Cost) -> Cost:
        return Cost(self.bytes + other.bytes, max(self.decision_ms, other.decision_ms))


def session_cost(policy: str, L: int, W: int, search: int = 0) -> Cost:
    """The charge of one session of ``policy`` on an ``L x W`` bin."""
    p = policy_cost(policy, search)
    b = SESSION_BASE_BYTES + p.bytes(L, W) + RESPONSE_CELL_BYTES * L * W
    return Cost(int(math.ceil(b)), p.decision_ms(L, W))


PHOTO_PIXEL_BYTES = 96
"""Peak memory of perceiving a photo per pixel: the decoded BGR image and the perception's
working images (Lab colours as floats, masks, the debug drawing); 84 to 88 bytes a pixel
measured at 1024, 2048 and 4096 px a side (docs/lab.md)."""


def image_cost(width: int, height: int) -> int:
    """Bytes perceiving a ``width x height`` photo may take (:data:`PHOTO_PIXEL_BYTES` a
    pixel) plus the upload itself (at most 10 MB)."""
    return PHOTO_PIXEL_BYTES * int(width) * int(height) + 12 * _MiB


def _largest_square(fits) -> int:
    """The largest side s (4..512) with ``fits(s)``, or 0."""
    lo, hi = 0, 512
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid - 1
    return lo if lo >= 4 else 0


def check(
    boards: list[tuple[str, int]],
    L: int,
    W: int,
    max_bytes: int,
    max_decision_s: float,
    what: str,
) -> Cost:
    """The charge of one request's boards (``(policy, search)`` each: one for a session, the
    human's and the agent's for a game) on an ``L x W`` bin, refused (413) when it is over
    ``max_bytes`` or one decision is over ``max_decision_s``; the message names the limit
    and the largest square bin that fits.

    Raises:
        TooLarge: the setup does not fit (nothing has been built).
    """

    def cost(a: int, b: int) -> Cost:
        out = Cost(0, 0.0)
        for p, s in boards:
            out = out + session_cost(p, a, b, s)
        return out

    total = cost(L, W)

    def fits(s: int) -> bool:
        c = cost(s, s)
        return c.bytes <= max_bytes and c.decision_ms <= 1000 * max_decision_s

    policy, search = boards[-1]
    who = f"{policy} + search {search}" if search else policy
    why = None
    if total.bytes > max_bytes:
        why = (
            f"{what} with {who} needs about {total.bytes / _MiB:.0f} MiB, over the "
            f"{max_bytes / _MiB:.0f} MiB one request may take (OREPACK_LAB_MAX_REQUEST_BYTES)"
        )
    elif total.decision_ms > 1000 * max_decision_s:
        why = (
            f"{what} with {who}: one decision takes about {total.decision_ms / 1000:.1f} s "
            f"of CPU, over the {max_decision_s:g} s a decision may take "
            "(OREPACK_LAB_MAX_DECISION_S)"
        )
    if why is not None:
        side = _largest_square(fits)
        raise TooLarge(
            why + "; " + (f"bins up to {side}x{side} fit {who}" if side else f"no bin fits {who}")
        )
    return total
