"""The compiled kernel of :mod:`orepack.fastplay` (imported on the first playout, so that
numba loads only when playouts are played; module-level functions, so that numba's disk cache
keeps them across processes)."""

import numba as nb
import numpy as np

u64 = nb.uint64
M1, M2, M4 = u64(0x5555555555555555), u64(0x3333333333333333), u64(0x0F0F0F0F0F0F0F0F)
H01 = u64(0x0101010101010101)
ZERO, ONE, S64 = u64(0), u64(1), u64(64)


@nb.njit(cache=True, inline="always")
def popcount(v):
    v = v - ((v >> ONE) & M1)
    v = (v & M2) + ((v >> u64(2)) & M2)
    v = (v + (v >> u64(4))) & M4
    return (v * H01) >> u64(56)


@nb.njit(cache=True, inline="always")
def split(m, c):
    """mask m placed at bit column c: (word, low part, high part)."""
    q = c >> 6
    sh = u64(c & 63)
    lo = m << sh
    hi = (m >> (S64 - sh)) if sh > ZERO else ZERO
    return q, lo, hi


@nb.njit(cache=True, inline="always")
def ctz(v):
    return popcount((v & (~v + ONE)) - ONE)


@nb.njit(cache=True, inline="always")
def probe(E, up, rows, h, x, y):
    """x where the rotation fits with its corner at (x, y); else the next row (< x) at
    which it can, by the first overlapping cell (bottom row first): its column's nearest
    free cell at or above it (``up``; -1 or less: none)."""
    # the bin's row x+i is E's row x+1+i, its column y is E's bit y+1
    for i in range(h - 1, -1, -1):
        q, lo, hi = split(rows[i], y + 1)
        a = E[x + 1 + i, q] & lo
        b = E[x + 1 + i, q + 1] & hi
        if a | b:
            bit = q * 64 + np.int64(ctz(a)) if a else (q + 1) * 64 + np.int64(ctz(b))
            nx = up[x + i, bit - 1] - i
            return nx if nx < x else x - 1
    return x


@nb.njit(cache=True)
def landing(E, up, L, W, rows, h, w, out):
    """out[y] = the deepest row at which the rotation fits in column y, -1 where none."""
    for y in range(W):
        out[y] = -1
        if y + w > W:
            continue
        x = L - h
        while x >= 0:
            v = probe(E, up, rows, h, x, y)
            if v == x:
                out[y] = x
                break
            x = v


@nb.njit(cache=True)
def any_fit(E, up, L, W, rows, h, w):
    for y in range(W - w + 1):
        x = L - h
        while x >= 0:
            v = probe(E, up, rows, h, x, y)
            if v == x:
                return True
            x = v
    return False


@nb.njit(cache=True)
def refresh(E, up, x0, y0, w):
    """``up[r, q]``: the deepest free row <= r of column q (-1: none), for the columns
    y0..y0+w-1 from row x0 down (a placement changes nothing above its box). Stale
    entries elsewhere are safe: the bin only fills, so a stale entry is a row at or below
    the true one, and :func:`probe` moves up at least one row."""
    L = up.shape[0]
    for q in range(y0, y0 + w):
        c = q + 1
        wd, sh = c >> 6, u64(c & 63)
        prev = up[x0 - 1, q] if x0 > 0 else -1
        for r in range(x0, L):
            if (E[r + 1, wd] >> sh) & ONE:
                up[r, q] = prev
            else:
                up[r, q] = r
                prev = r


@nb.njit(cache=True, inline="always")
def contact(E, border, h, x, y):
    # border row i is the bin's row x-1+i (E's row x+i), its bit t the bin's column y-1+t
    e = u64(0)
    for i in range(h + 2):
        for wt in range(4):
            m = border[i, wt]
            if m:
                q, lo, hi = split(m, y)
                e += u64(wt + 1) * (popcount(E[x + i, q] & lo) + popcount(E[x + i, q + 1] & hi))
    return np.int64(e)


@nb.njit(cache=True)
def put(E, rows, h, x, y, on):
    for i in range(h):
        q, lo, hi = split(rows[i], y + 1)
        if on:
            E[x + 1 + i, q] |= lo
            E[x + 1 + i, q + 1] |= hi
        else:
            E[x + 1 + i, q] &= ~lo
            E[x + 1 + i, q + 1] &= ~hi


@nb.njit(cache=True)
def best_edges(E, up, L, W, j, hw, rows, border, unique, land):
    """The best edges in contact of pool ore j over its landing-row placements, -1 where
    it fits nowhere."""
    best = -1
    for k in range(4):
        if not unique[j, k]:
            continue
        h, w = hw[j, k, 0], hw[j, k, 1]
        landing(E, up, L, W, rows[j, k], h, w, land)
        for y in range(W):
            x = land[y]
            if x >= 0:
                e = contact(E, border[j, k], h, x, y)
                if e > best:
                    best = e
    return best


@nb.njit(cache=True)
def walled(b, E):
    """E: the bin with a wall around it (rows 0 and L+1, bits 0 and W+1 and above set)."""
    L, W = b.shape
    E[:, :] = ~ZERO
    for x in range(L):
        for y in range(W):
            if not b[x, y]:
                c = y + 1
                E[x + 1, c >> 6] &= ~(ONE << u64(c & 63))


@nb.njit(cache=True)
def run(bins, streams, horizon, lookahead, top_k, hw, ncells, rows, border, unique):
    R, L, W = bins.shape
    T = streams.shape[1]
    N = hw.shape[0]
    filled = np.zeros(R, np.int64)
    steps = np.zeros(R, np.int64)
    E = np.empty((L + 2, (W + 2) // 64 + 2), np.uint64)
    up = np.empty((L, W), np.int64)
    land = np.zeros((4, W), np.int64)
    land2 = np.zeros(W, np.int64)
    unfit = np.zeros(N, np.bool_)
    mult = 4 * W * L + 1
    K = min(top_k, 4 * W)
    tk = np.empty(K, np.int64)  # lookahead: the top-K keys, descending
    ta = np.empty(K, np.int64)  # and their actions
    for r in range(R):
        walled(bins[r], E)
        refresh(E, up, 0, 0, W)
        unfit[:] = False
        n_unfit = 0
        pos = 0
        placed = 0
        while True:
            while pos < T and unfit[streams[r, pos]]:
                pos += 1
            if pos >= T or n_unfit == N or (horizon >= 0 and placed >= horizon):
                break
            j = streams[r, pos]
            best_key = -1
            best_a = -1
            nk = 0
            for k in range(4):
                if not unique[j, k]:
                    continue
                h, w = hw[j, k, 0], hw[j, k, 1]
                landing(E, up, L, W, rows[j, k], h, w, land[k])
                for y in range(W):
                    x = land[k, y]
                    if x < 0:
                        continue
                    e = contact(E, border[j, k], h, x, y)
                    key = e * mult + x * (4 * W) + (W - 1 - y) * 4 + (3 - k)
                    if not lookahead:
                        if key > best_key:
                            best_key = key
                            best_a = k * W + y
                    elif nk < K or key > tk[nk - 1]:  # insert into the sorted top-K
                        i = nk if nk < K else K - 1
                        while i > 0 and tk[i - 1] < key:
                            tk[i] = tk[i - 1]
                            ta[i] = ta[i - 1]
                            i -= 1
                        tk[i] = key
                        ta[i] = k * W + y
                        if nk < K:
                            nk += 1
            if (not lookahead and best_a < 0) or (lookahead and nk == 0):
                # the ore fits nowhere: set aside (the bin only fills: it never fits again);
                # and every other pool ore that fits nowhere now (the same moves as marking
                # each when its turn comes, fewer steps)
                unfit[j] = True
                n_unfit += 1
                for jj in range(N):
                    if unfit[jj]:
                        continue
                    ok = False
                    for k in range(4):
                        if any_fit(E, up, L, W, rows[jj, k], hw[jj, k, 0], hw[jj, k, 1]):
                            ok = True
                            break
                    if not ok:
                        unfit[jj] = True
                        n_unfit += 1
                continue
            if lookahead:
                p2 = pos + 1
                j2 = streams[r, p2] if p2 < T else -1
                best_s = -1
                for i in range(nk):
                    a = ta[i]
                    k = a // W
                    y = a % W
                    x = land[k, y]
                    total = tk[i] // mult
                    if j2 >= 0:
                        h = hw[j, k, 0]
                        put(E, rows[j, k], h, x, y, True)
                        # (up is left stale by the trial placement: safe, see refresh)
                        nb2 = best_edges(E, up, L, W, j2, hw, rows, border, unique, land2)
                        put(E, rows[j, k], h, x, y, False)
                        if nb2 > 0:
                            total += nb2
                    sc = total * mult + (tk[i] % mult)
                    if sc > best_s:
                        best_s = sc
                        best_a = a
            k = best_a // W
            y = best_a % W
            x = land[k, y]
            put(E, rows[j, k], hw[j, k, 0], x, y, True)
            refresh(E, up, x, y, hw[j, k, 1])
            filled[r] += ncells[j, k]
            pos += 1
            placed += 1
        steps[r] = placed
    return filled, steps
