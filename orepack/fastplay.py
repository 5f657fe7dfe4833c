"""Compiled playouts: the episode rules of :class:`orepack.playouts.Rollouts` as one numba
kernel over all R playouts, one bin at a time, the same moves as the torch engine.

Why compiled, not batched torch: a playout step is a few thousand tiny operations (the current
ore's landing rows, the contact edges of each landing placement, one argmax), and torch spends
far more on dispatching its small operators than on the arithmetic (``benchmarks/bench_playouts.py``
measures both engines side by side). Here a step is:

* **the bin as 64-bit rows** with a wall around it, each ore row a bit mask;
* **landing rows by scanning up from the floor with jumps**: for each distinct rotation and
  column, the deepest row at which no ore row overlaps (the ore's bottom row tested first);
  at an overlap the scan jumps to the row where the overlapping cell's column has its nearest
  free cell above (a per-column table refreshed in the placed ore's columns only). This equals
  the overlap-count definition of :func:`orepack.nfm.landing_from_counts` (a row is feasible
  iff no ore cell overlaps an occupied or outside cell);
* **contact edges from the ore's border masks**: the sum, over the cells that border the ore,
  of how many ore edges touch that cell (:attr:`orepack.nfm.KernelBank.edges`, as masks of
  weight 1..4) times whether the cell is occupied or a wall (popcounts): the same number as
  the torch engine's correlation of the neighbour-count map with the ore.
* greedy-contact's key (edges, then bottom-left) or lookahead-contact's (edges now + the next
  ore's best edges on the after-state over the top-K placements), the keys of
  :func:`orepack.playouts.keys_from_contact` and :func:`orepack.playouts.lookahead_contact_actions`.

The kernel is compiled on first use and cached on disk (numba's ``cache=True``: beside this
file, or in the user's cache folder when the package folder is read-only), so only the very first
process on a machine pays the compile (:func:`warm_up` times it; the benchmark prints it).
"""

from __future__ import annotations

import numpy as np

__all__ = ["PoolTables", "run_playouts", "warm_up"]

#: the widest ore box (with its border) one 64-bit word holds; wider pools play on the torch engine
MAX_WIDTH = 62


class PoolTables:
    """The pool's rotations as bit tables for the kernel: per pool position ``j`` and rotation
    ``k``, the box ``(h, w)``, each row of the ore as a bit mask (bit t: column t), its cell
    count, and its border: per row ``-1..h`` and weight 1..4, the mask of the cells at columns
    ``-1..w`` that ``weight`` ore edges touch (:attr:`orepack.nfm.KernelBank.edges`); and the
    unique-rotation flags.

    Raises:
        ValueError: kernels wider than :data:`MAX_WIDTH` (``Rollouts`` plays those on torch).
    """

    def __init__(self, kernels: np.ndarray, edges: np.ndarray, unique: np.ndarray):
        # kernels (N, 4, s, s), edges (N, 4, s+2, s+2), unique (N, 4)
        N, _, s, _ = kernels.shape
        if s > MAX_WIDTH:
            raise ValueError(f"ores wider than {MAX_WIDTH} cells need the torch engine")
        self.N = N
        self.hw = np.zeros((N, 4, 2), np.int64)
        self.ncells = np.zeros((N, 4), np.int64)
        self.rows = np.zeros((N, 4, s), np.uint64)
        self.border = np.zeros((N, 4, s + 2, 4), np.uint64)
        bit = np.uint64(1) << np.arange(s + 2, dtype=np.uint64)
        for j in range(N):
            for k in range(4):
                m = kernels[j, k] > 0.5
                rr, cc = np.nonzero(m)
                h, w = rr.max() + 1, cc.max() + 1
                self.hw[j, k] = (h, w)
                self.ncells[j, k] = m.sum()
                for i in range(h):
                    self.rows[j, k, i] = np.bitwise_or.reduce(np.where(m[i], bit[:s], 0))
                e = np.rint(edges[j, k]).astype(np.int64)
                for i in range(h + 2):
                    for wt in range(1, 5):
                        self.border[j, k, i, wt - 1] = np.bitwise_or.reduce(
                            np.where(e[i] == wt, bit, 0)
                        )
        self.unique = np.ascontiguousarray(unique, dtype=np.bool_)


def _kernel():
    from ._fastplay_kernel import run

    return run


def run_playouts(
    tables: PoolTables,
    after: np.ndarray,
    streams: np.ndarray,
    horizon: int | None,
    lookahead: bool,
    top_k: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Final filled cells ``(R,)`` and placements ``(R,)`` of R playouts from ``after (R, L,
    W)`` (0/1; read only), playout ``r`` drawing pool positions in order from ``streams[r]``;
    see :class:`PoolTables` and the module docstring for the rules."""
    b = np.ascontiguousarray(after, dtype=np.uint8)
    base = b.reshape(b.shape[0], -1).sum(axis=1).astype(np.int64)
    s = np.ascontiguousarray(streams, dtype=np.int64)
    add, steps = _kernel()(
        b,
        s,
        -1 if horizon is None else int(horizon),
        bool(lookahead),
        int(top_k),
        tables.hw,
        tables.ncells,
        tables.rows,
        tables.border,
        tables.unique,
    )
    return base + add, steps


def warm_up() -> float:
    """Compile (or load from the disk cache) the kernel on a tiny playout; its seconds."""
    import time

    t = time.perf_counter()
    m = np.zeros((1, 4, 2, 2), np.float32)
    m[0, :, :2, :2] = 1
    e = np.zeros((1, 4, 4, 4), np.float32)
    e[0, :, 0, 1:3] = e[0, :, 3, 1:3] = e[0, :, 1:3, 0] = e[0, :, 1:3, 3] = 1
    u = np.array([[True, False, False, False]])
    tab = PoolTables(m, e, u)
    for la in (False, True):
        run_playouts(tab, np.zeros((1, 4, 4), np.uint8), np.zeros((1, 8), np.int64), None, la, 8)
    return time.perf_counter() - t
