"""The memory-traffic floor of one hash-grid step on a CPU, for `neudon bench encoding`.

Why: issue 2 asks for a 10x speed-up over the dense reference at the paper size. Whether that is reachable
on a given machine depends on how long it takes merely to move the bytes one batch touches in the fast
path's layout, whatever the code computes. This times that traffic alone, with the batch's corner rows and
their slots in the compact gradient computed beforehand (untimed):
- gather: read the 8 corner rows of every (point, level) and add them up (the forward without weights);
- scatter: add a constant into the compact gradient row of every (point, level, corner) (the backward
  without weights, touched-row marks or ranks);
- rows: read and write parameter and both moments of each distinct touched row once (the lazy step
  without its arithmetic).
Threads split the work as the real kernels do (point chunks for the gather, levels for the scatter).
"""

from __future__ import annotations

import numpy as np
import torch

from neudon_core.fields import hashgrid_cpu as hc

if hc.AVAILABLE:
    from numba import njit, prange

    # the same loop orders and prefetch distances as the real kernels, minus their arithmetic
    @njit(cache=True, parallel=True)
    def _gather(rows, table, chunk, out):
        L, N, _ = rows.shape
        F = table.shape[1]
        for ch in prange((N + chunk - 1) // chunk):
            hi = min(N, ch * chunk + chunk)
            for lvl in range(L):
                for n in range(ch * chunk, hi):
                    hc._prefetch_corners(table, rows, lvl, n, hi)
                    for f in range(F):
                        s = np.float32(0.0)
                        for c in range(8):
                            s += table[rows[lvl, n, c], f]
                        out[n, lvl * F + f] = s

    @njit(cache=True, parallel=True)
    def _scatter(slots, level_order, vals):
        L, N, _ = slots.shape
        F = vals.shape[1]
        for i in prange(level_order.shape[0]):
            lvl = level_order[i]
            for n in range(N):
                hc._prefetch_corners(vals, slots, lvl, n, N)
                for c in range(8):
                    k = slots[lvl, n, c]
                    for f in range(F):
                        vals[k, f] += np.float32(1.0)

    @njit(cache=True, parallel=True)
    def _touch_rows(p, mom, distinct):
        F = p.shape[1]
        R = distinct.shape[0]
        for i in prange(R):
            if i + hc._AHEAD_ROWS < R:
                hc._prefetch_row(p, distinct[i + hc._AHEAD_ROWS])
                hc._prefetch_row(mom, distinct[i + hc._AHEAD_ROWS])
            r = distinct[i]
            for f in range(F):
                p[r, f] += np.float32(1e-9)
                mom[r, f] += np.float32(1e-9)
                mom[r, F + f] += np.float32(1e-9)


def floor_phases(grid, x, repeats: int, warmup: int, timer) -> dict[str, list[float]]:
    """Times of the bare gather / scatter / row pass for the batch x on `grid` (CPU float32 table)."""
    meta = grid._kernel_meta()
    La = grid.n_active
    with torch.no_grad():
        _, _, rows_t, _ = hc.encode(meta, x, grid.table, La, grid.out_dim, keep=True)  # the kernels' own rows
    rows = rows_t.numpy().copy()
    table = grid.table.detach().numpy()
    F = table.shape[1]
    distinct = np.unique(rows).astype(np.int64)
    slots = np.searchsorted(distinct, rows).astype(rows.dtype)  # each corner's row in the compact gradient
    out = np.zeros((rows.shape[1], grid.out_dim), dtype=np.float32)
    vals = np.zeros((distinct.shape[0], F), dtype=np.float32)
    p = table.copy()
    mom = np.zeros((table.shape[0], 2 * F), dtype=np.float32)
    order = hc._level_order(La)
    phases = {
        "forward": lambda: _gather(rows, table, hc._GATHER_CHUNK, out),
        "backward": lambda: _scatter(slots, order, vals),
        "step": lambda: _touch_rows(p, mom, distinct),
    }
    times: dict[str, list[float]] = {k: [] for k in phases}
    for it in range(warmup + repeats):
        for k, fn in phases.items():
            dt = timer(fn)
            if it >= warmup:
                times[k].append(dt)
    return times
