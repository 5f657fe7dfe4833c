"""Generated packing tasks (a library, its pool and a bin) and the seed ranges they come from.

A *task* is what one episode stream needs: a :class:`~orepack.ores.Library` whose ores are the
pool, and a bin ``(L, W)``. :func:`generated_task` makes one from a seed; its ore sizes, shapes,
pool size and bin all vary with the seed (:class:`TaskSpace` says how far):

* bins from 10x10 to 60x60, not only square (aspect up to 2:1);
* pools of 3 to 25 distinct ores;
* ore boxes scaled to the bin (its shorter side over 2.5 to 7), at most ``max_ore`` cells a side, at least 4 cells an ore;
* four shape families, mixed per library: **blobs** (a star-shaped outline with radius noise,
  rasterized, optionally notched so it is non-convex: :func:`orepack.ores.random_ore`),
  **polygons** (the convex hull of such an outline), **polyominoes** (cells grown at random
  from one cell) and **rectangles**.

Seed ranges, disjoint by construction (``tests/test_generate.py`` asserts it):

===================  =====================  ===============================================
range                name                   used by
===================  =====================  ===============================================
0 .. 9 999           ``SCREEN_SEEDS``       screens that choose settings (episode seeds)
10 000 .. 999 999    ``EVAL_SEEDS``         reported numbers: the reproduce cells (10 000..),
                                            the paired tables, held-out generated tasks
1 000 000 ..         ``TRAIN_SEEDS``        training: generated training tasks and every
                                            episode stream a trainer plays
===================  =====================  ===============================================

A generated task's seed picks its library and bin; its episodes take seeds of their own, from
the same range. Held-out sets (never trained on): library 2, the five ESICUP libraries, the
generalization set and tasks generated from ``EVAL_SEEDS`` (``heldout_tasks``). Library 1's
instances may be trained on (their episode streams from ``TRAIN_SEEDS``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import OrepackError
from .ores import Library, Ore, random_ore, trim

__all__ = [
    "SCREEN_SEEDS",
    "EVAL_SEEDS",
    "TRAIN_SEEDS",
    "TaskSpace",
    "Task",
    "generated_task",
    "random_polyomino",
    "training_tasks",
    "heldout_tasks",
    "heldout_seeds",
    "seed_range_of",
    "train_seed",
]

SCREEN_SEEDS = range(0, 10_000)
EVAL_SEEDS = range(10_000, 1_000_000)
TRAIN_SEEDS = range(1_000_000, 2**62)

#: inside TRAIN_SEEDS: task seeds from 2 000 000 (up to 100 000 000), episode streams above
_TRAIN_TASKS = 1_000_000
_TRAIN_STREAMS = 100_000_000


def seed_range_of(seed: int) -> str:
    """``"screen"``, ``"eval"`` or ``"train"``: the range a seed belongs to."""
    for name, r in (("screen", SCREEN_SEEDS), ("eval", EVAL_SEEDS), ("train", TRAIN_SEEDS)):
        if seed in r:
            return name
    raise ValueError(f"seed {seed} is outside every seed range")


def train_seed(*parts: int) -> int:
    """A training episode-stream seed in ``TRAIN_SEEDS`` for up to four small integers in
    ``[0, 1000)`` (run seed, round, task, bin, ...): distinct tuples give distinct seeds, never
    a task seed."""
    if not 1 <= len(parts) <= 4 or any(not 0 <= int(p) < 1000 for p in parts):
        raise OrepackError(
            f"a training run's seed and its parts must be integers from 0 to 999, got {parts}"
        )
    v = 0
    for p in parts:
        v = v * 1000 + int(p)
    return _TRAIN_STREAMS + v * 10 + len(parts)


@dataclass(frozen=True)
class TaskSpace:
    """How far generated tasks vary."""

    bin_min: int = 10
    """shortest bin side"""
    bin_max: int = 60
    """longest bin side"""
    max_cells: int = 3600
    """bins of more cells are drawn again (training keeps bins small: each cell costs)"""
    pool: tuple[int, int] = (3, 25)
    """pool size range (inclusive)"""
    scale: tuple[float, float] = (2.5, 7.0)
    """the bin's shorter side over the largest ore side"""
    max_ore: int = 20
    """largest ore side in cells"""
    kinds: tuple[str, ...] = ("blob", "polygon", "polyomino", "rectangle")


@dataclass(frozen=True)
class Task:
    """A generated packing task: the library (all of its ores are the pool) and the bin."""

    seed: int
    library: Library
    bin: tuple[int, int]
    kind: str  # the library's shape mix, e.g. "blob+polyomino"

    @property
    def name(self) -> str:
        return self.library.name

    def describe(self) -> str:
        L, W = self.bin
        return f"{self.name}: {len(self.library.ores)} ores ({self.kind}), bin {L}x{W}"


def random_polyomino(rng: np.random.Generator, size: tuple[int, int], id: str = "P") -> Ore:
    """A random polyomino in a box of at most ``size`` cells: cells grown from one cell by
    adding random 4-neighbours inside the box, 35-85 % of the box's cells."""
    H, Wd = size
    h = int(rng.integers(max(1, (H + 1) // 2), H + 1))
    w = int(rng.integers(max(1, (Wd + 1) // 2), Wd + 1))
    target = max(1, int(round(rng.uniform(0.35, 0.85) * h * w)))
    m = np.zeros((h, w), np.uint8)
    m[int(rng.integers(h)), int(rng.integers(w))] = 1
    while int(m.sum()) < target:
        xs, ys = np.nonzero(m)
        i = int(rng.integers(len(xs)))
        dx, dy = ((1, 0), (-1, 0), (0, 1), (0, -1))[int(rng.integers(4))]
        x, y = xs[i] + dx, ys[i] + dy
        if 0 <= x < h and 0 <= y < w:
            m[x, y] = 1
    return Ore.from_rows(id, trim(m), kind="polyomino")


def _ore(rng: np.random.Generator, kind: str, size: tuple[int, int], id: str) -> Ore:
    if kind == "polyomino":
        return random_polyomino(rng, size, id=id)
    if kind == "rectangle":
        h = int(rng.integers(1, size[0] + 1))
        w = int(rng.integers(1, size[1] + 1))
        return Ore.from_rows(id, np.ones((h, w), np.uint8), kind="rectangle")
    o = random_ore(rng, size, convex=(kind == "polygon"), id=id)
    return o


def _canonical(m: np.ndarray) -> bytes:
    return min(np.rot90(m, k).tobytes() + bytes(np.rot90(m, k).shape) for k in range(4))


def generated_task(seed: int, space: TaskSpace | None = None, name: str | None = None) -> Task:
    """The task of ``seed`` (deterministic: the same seed and space give the same task)."""
    sp = space or TaskSpace()
    rng = np.random.default_rng([seed, 0x7A5C])
    while True:
        L = int(rng.integers(sp.bin_min, sp.bin_max + 1))
        W = int(np.clip(round(L * rng.uniform(0.5, 2.0)), sp.bin_min, sp.bin_max))
        if L * W <= sp.max_cells:
            break
    n = int(rng.integers(sp.pool[0], sp.pool[1] + 1))
    n_kinds = int(rng.integers(1, 3))
    kinds = sorted(set(rng.choice(list(sp.kinds), size=n_kinds).tolist()))
    side = int(np.clip(round(min(L, W) / rng.uniform(*sp.scale)), 4, min(sp.max_ore, L, W)))
    ores: list[Ore] = []
    seen: set[bytes] = set()
    tries = 0
    nm = name or f"gen{seed}"
    while len(ores) < n and tries < 200 * n:
        tries += 1
        if tries % (20 * n) == 0 and side < min(L, W, sp.max_ore):
            side += 1  # too few distinct shapes of this size: larger ones
        kind = kinds[int(rng.integers(len(kinds)))]
        # each ore its own box, between 60 % and all of the library's largest side
        lo = max(2, int(np.ceil(0.6 * side)))
        s = (int(rng.integers(lo, side + 1)), int(rng.integers(lo, side + 1)))
        o = _ore(rng, kind, s, id=f"{nm}-{len(ores) + 1:02d}")
        key = _canonical(o.matrix)
        if key in seen or o.area < 4 or not o.fits_bin(L, W):
            continue
        seen.add(key)
        ores.append(o)
    lib = Library(name=nm, ores=tuple(ores), bins={"default": (L, W)})
    return Task(seed=seed, library=lib, bin=(L, W), kind="+".join(kinds))


def training_tasks(n: int, start: int = 0, space: TaskSpace | None = None) -> list[Task]:
    """``n`` generated training tasks (task seeds from ``TRAIN_SEEDS``)."""
    return [generated_task(TRAIN_SEEDS.start + _TRAIN_TASKS + start + i, space) for i in range(n)]


def heldout_seeds(n: int, start: int = 0) -> list[int]:
    """The task seeds of :func:`heldout_tasks` (from ``EVAL_SEEDS``, 500 000 on: the reproduce
    cells' episode seeds start at 10 000 and never reach it)."""
    return [500_000 + start + i for i in range(n)]


def heldout_tasks(n: int, start: int = 0, space: TaskSpace | None = None) -> list[Task]:
    """``n`` held-out generated tasks (task seeds :func:`heldout_seeds`), never trained on."""
    return [
        generated_task(s, space, name=f"heldout{start + i}")
        for i, s in enumerate(heldout_seeds(n, start))
    ]
