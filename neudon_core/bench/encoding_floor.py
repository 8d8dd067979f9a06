"""The memory-traffic floor of one hash-grid step on a CPU, for `neudon bench encoding`.

Why: issue 2 asks for a 10x speed-up over the dense reference at the paper size. Whether that is reachable
on a given machine depends on how long it takes merely to move the bytes one batch touches, whatever the
code does. This times that traffic alone, with the batch's corner rows computed beforehand (untimed):
- gather: read the 8 corner rows of every (point, level) and add them up (the forward without weights);
- scatter: add a constant into the 8 corner rows of every (point, level) of a persistent accumulator (the
  backward without weights, marks or compaction);
- rows: read and write parameter and both moments of each distinct touched row once (the lazy step
  without its arithmetic).
Threads split the work as the real kernels do (point chunks for the gather, levels for the scatter).
"""

from __future__ import annotations

import numpy as np

from neudon_core.fields import hashgrid_cpu as hc

if hc.AVAILABLE:
    from numba import njit, prange

    @njit(cache=True, parallel=True)
    def _corner_rows(x, res, offsets, hashed, mask, bound, n_active, rows):
        for n in prange(x.shape[0]):
            for lvl in range(n_active):
                x0, y0, z0, fx, fy, fz = hc._cell(x, n, bound, res[lvl])
                for c in range(8):
                    rows[lvl, n, c] = hc._corner_row(x0 + (c & 1), y0 + ((c >> 1) & 1), z0 + ((c >> 2) & 1),
                                                     res[lvl], hashed[lvl], mask, offsets[lvl])

    @njit(cache=True, parallel=True)
    def _gather(rows, table, chunk, out):
        L, N, _ = rows.shape
        F = table.shape[1]
        for ch in prange((N + chunk - 1) // chunk):
            for lvl in range(L):
                for n in range(ch * chunk, min(N, ch * chunk + chunk)):
                    for f in range(F):
                        s = np.float32(0.0)
                        for c in range(8):
                            s += table[rows[lvl, n, c], f]
                        out[n, lvl * F + f] = s

    @njit(cache=True, parallel=True)
    def _scatter(rows, level_order, gbuf):
        L, N, _ = rows.shape
        F = gbuf.shape[1]
        for i in prange(level_order.shape[0]):
            lvl = level_order[i]
            for n in range(N):
                for c in range(8):
                    r = rows[lvl, n, c]
                    for f in range(F):
                        gbuf[r, f] += np.float32(1.0)

    @njit(cache=True, parallel=True)
    def _touch_rows(p, mom, distinct):
        F = p.shape[1]
        for i in prange(distinct.shape[0]):
            r = distinct[i]
            for f in range(F):
                p[r, f] += np.float32(1e-9)
                mom[r, f] += np.float32(1e-9)
                mom[r, F + f] += np.float32(1e-9)


def floor_phases(grid, x, repeats: int, warmup: int, timer) -> dict[str, list[float]]:
    """Times of the bare gather / scatter / row pass for the batch x on `grid` (CPU float32 table)."""
    meta = grid._kernel_meta()
    La = grid.n_active
    xn = x.detach().contiguous().numpy()
    rows = np.empty((La, xn.shape[0], 8), dtype=np.int64)
    _corner_rows(xn, meta.res, meta.offsets, meta.hashed, meta.mask, meta.bound, La, rows)
    table = grid.table.detach().numpy()
    F = table.shape[1]
    distinct = np.unique(rows)
    out = np.zeros((xn.shape[0], grid.out_dim), dtype=np.float32)
    gbuf = np.zeros_like(table)
    p = table.copy()
    mom = np.zeros((table.shape[0], 2 * F), dtype=np.float32)
    order = hc._level_order(La)
    phases = {
        "forward": lambda: _gather(rows, table, 2048, out),
        "backward": lambda: _scatter(rows, order, gbuf),
        "step": lambda: _touch_rows(p, mom, distinct),
    }
    times: dict[str, list[float]] = {k: [] for k in phases}
    for it in range(warmup + repeats):
        for k, fn in phases.items():
            dt = timer(fn)
            if it >= warmup:
                times[k].append(dt)
    return times
