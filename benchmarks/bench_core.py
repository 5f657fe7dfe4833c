"""Core speed benchmarks. Prints a Markdown table; numbers go to docs/benchmarks.md.

    .venv/bin/python benchmarks/bench_core.py

1. NFM + mask + landing rows for the 4 rotations of one ore on a 60x80 bin, against a plain
   numpy sliding-window einsum written here (same run, same inputs), for a library-1 ore and
   a library-2 ore.
2. The batched torch path: per-bin cost of NFM + landing + mask for 256 bins.
3. Vectorized environment steps per second (20x20 bin, random masked actions).
"""

from __future__ import annotations

import time
from functools import partial

import numpy as np
import torch
from numpy.lib.stride_tricks import sliding_window_view

from orepack.nfm import KernelBank, analyse, landing_from_counts, mask_from_landing, overlap_counts
from orepack.ores import load_library
from orepack.vector import PackEngine

torch.set_num_threads(1)


def einsum_nfm(M: np.ndarray, ore: np.ndarray):
    """The baseline: plain numpy, one sliding-window einsum per rotation, then mask/landing."""
    L, W = M.shape
    nfm = np.empty((4, L, W))
    for k in range(4):
        r = np.rot90(ore, k)
        h, w = r.shape
        pad = np.ones((L + h - 1, W + w - 1))
        pad[:L, :W] = M
        nfm[k] = np.einsum("xyij,ij->xy", sliding_window_view(pad, (h, w)), r) / r.sum()
    feas = nfm == 0
    any_ = feas.any(axis=1)
    landing = np.where(any_, L - 1 - np.argmax(feas[:, ::-1, :], axis=1), -1)
    return nfm, landing, any_.reshape(-1)


def batched(bins: torch.Tensor, bank: KernelBank, which: torch.Tensor):
    """NFM + landing + mask of ore ``which[b]`` on every bin ``b`` (the training path)."""
    c = overlap_counts(bins, bank.kernels[which])
    land = landing_from_counts(c)
    return mask_from_landing(land, bank.unique[which]), c / bank.areas[which][:, None, None, None]


def median_ms(fn, n: int) -> float:
    fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts) * 1e3)


def main() -> None:
    rng = np.random.default_rng(0)
    M = np.zeros((60, 80), np.uint8)
    M[35:, :] = rng.random((25, 80)) < 0.6
    rows = [
        "| case | orepack (ms, median) | numpy einsum (ms, median) | speed-up |",
        "|---|---|---|---|",
    ]
    for lib, oid in (("library1", "L1-19"), ("library2", "L2-S"), ("library2", "L2-Z")):
        ore = load_library(lib)[oid].matrix
        bank = KernelBank.build([ore])
        ref = einsum_nfm(M, ore)
        got = analyse(M, ore)
        assert np.allclose(got.nfm, ref[0]) and np.array_equal(got.landing, ref[1])
        ours = median_ms(partial(analyse, M, ore), 200)
        base = median_ms(partial(einsum_nfm, M, ore), 50)
        rows.append(
            f"| 60x80 bin, {oid} ({ore.shape[0]}x{ore.shape[1]}) | {ours:.3f} | {base:.3f} | {base / ours:.1f}x |"
        )
    print("\n".join(rows))

    print(
        "\n| batched path (256 bins, 4 rotations each) | total ms | per bin (us) |\n|---|---|---|"
    )
    for lib, size in (("library1", (20, 20)), ("library2", (60, 60))):
        pool = load_library(lib).ores
        bank = KernelBank.build(pool)
        B = 256
        bins = torch.from_numpy((rng.random((B, *size)) < 0.3).astype(np.float32))
        which = torch.from_numpy(rng.integers(0, len(pool), B))

        ms = median_ms(partial(batched, bins, bank, which), 10)
        print(f"| {lib} {size[0]}x{size[1]} | {ms:.1f} | {ms / B * 1e3:.0f} |")

    print("\n| vectorized env (20x20, S-5-1, random masked actions) | env steps/s |\n|---|---|")
    for B in (1, 16, 64):
        eng = PackEngine("library1", "S-5-1", num_envs=B)
        eng.reset(seeds=list(range(B)))
        g = torch.Generator().manual_seed(0)
        n = 0
        t = time.perf_counter()
        while time.perf_counter() - t < 3.0:
            m = eng.action_masks().float() + 1e-9
            a = torch.multinomial(m, 1, generator=g)[:, 0]
            eng.step(a)
            eng.reset_done()
            n += B
        print(f"| B = {B} | {n / (time.perf_counter() - t):.0f} |")


if __name__ == "__main__":
    main()
