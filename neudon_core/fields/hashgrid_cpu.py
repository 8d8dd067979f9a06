"""Fused CPU kernels (numba) for the hash grid's hot path and the lazy AdamW row update.

Why: in plain torch on a CPU the fast path's floor is bookkeeping, not arithmetic: sorting every level's
corner rows to coalesce the table gradient, and gathering / scattering the touched rows of the parameter
and both moments for the optimiser (issue 2: 2x over the dense reference, 10x wanted). Compiled loops
remove both: the backward scatter-adds into a persistent accumulator and marks the rows it touched (levels
own disjoint rows, so threads split by level and never race), a scan of the marks yields the sorted,
distinct rows, and the optimiser updates those rows in place in one pass over parameter and moments.

Scope: points that do not need an input gradient (ray samples, numerical-gradient taps). Anything that
needs d/dx or double backward takes the differentiable torch path in `hashgrid_sparse`. The index and
weight arithmetic repeats `HashGrid._fast_weights` in float32, in the same order, so both paths pick the
same corners. Kernels compile once and are cached on disk (numba `cache=True`).
"""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import Tensor

try:  # numba is a dependency; the torch path stays correct without it
    import numba
    from numba import njit, prange

    AVAILABLE = os.environ.get("NEUDON_CPU_KERNELS", "1") != "0"
    if "NUMBA_THREADING_LAYER" not in os.environ:  # OpenMP (torch ships it) before TBB: no version warning
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

P1, P2 = 2654435761, 805459861

if AVAILABLE:

    @njit(cache=True, inline="always")
    def _axis(xv, bound, r):
        """Lower corner and fraction along one axis (float32, as the torch fast path)."""
        u = (xv / bound + np.float32(1.0)) * np.float32(0.5)
        if u < np.float32(0.0):
            u = np.float32(0.0)
        elif u > np.float32(1.0):
            u = np.float32(1.0)
        pos = u * np.float32(r)
        p0 = np.int64(np.floor(pos))
        if p0 > r - 1:
            p0 = r - 1
        return p0, pos - np.float32(p0)

    @njit(cache=True, inline="always")
    def _cell(x, n, bound, r):
        """Lower cell corner and fractions of point n on a level of resolution r."""
        x0, fx = _axis(x[n, 0], bound, r)
        y0, fy = _axis(x[n, 1], bound, r)
        z0, fz = _axis(x[n, 2], bound, r)
        return x0, y0, z0, fx, fy, fz

    @njit(cache=True, inline="always")
    def _dweights(bx, by, bz, wx, wy, wz, sx, sy, sz):
        """d (trilinear weight of a corner) / d x per axis, in the torch path's product order."""
        return wz * wy * (sx if bx else -sx), wz * (sy if by else -sy) * wx, (sz if bz else -sz) * wy * wx

    @njit(cache=True, inline="always")
    def _corner(c, fx, fy, fz):
        """Offsets (0 / 1 per axis) of cell corner c = bx + 2 by + 4 bz and its per-axis linear factors."""
        bx, by, bz = c & 1, (c >> 1) & 1, (c >> 2) & 1
        wx = fx if bx else np.float32(1.0) - fx
        wy = fy if by else np.float32(1.0) - fy
        wz = fz if bz else np.float32(1.0) - fz
        return bx, by, bz, wx, wy, wz

    @njit(cache=True, inline="always")
    def _corner_row(cx, cy, cz, r, hashed, mask, offset):
        if hashed:
            return ((cx ^ (cy * P1) ^ (cz * P2)) & mask) + offset
        s = r + 1
        return cx + cy * s + cz * s * s + offset

    @njit(cache=True, parallel=True)
    def _forward(x, table, res, offsets, hashed, mask, bound, n_active, chunk, out):
        N = x.shape[0]
        F = table.shape[1]
        n_chunks = (N + chunk - 1) // chunk
        for ch in prange(n_chunks):
            acc = np.zeros(F, dtype=np.float32)
            lo = ch * chunk
            hi = min(N, lo + chunk)
            for lvl in range(n_active):  # level-major inside a chunk: one level's rows stay in cache
                r = res[lvl]
                h = hashed[lvl]
                off = offsets[lvl]
                for n in range(lo, hi):
                    x0, y0, z0, fx, fy, fz = _cell(x, n, bound, r)
                    for f in range(F):
                        acc[f] = 0.0
                    for c in range(8):
                        bx, by, bz, wx, wy, wz = _corner(c, fx, fy, fz)
                        w = wz * wy * wx
                        row = _corner_row(x0 + bx, y0 + by, z0 + bz, r, h, mask, off)
                        for f in range(F):
                            acc[f] += w * table[row, f]
                    for f in range(F):
                        out[n, lvl * F + f] = acc[f]

    @njit(cache=True, parallel=True)
    def _backward(x, grad, res, offsets, hashed, mask, bound, level_order, F, gbuf, flags):
        N = x.shape[0]
        for i in prange(level_order.shape[0]):  # levels own disjoint rows: no two threads write one row
            lvl = level_order[i]
            r = res[lvl]
            h = hashed[lvl]
            off = offsets[lvl]
            for n in range(N):
                x0, y0, z0, fx, fy, fz = _cell(x, n, bound, r)
                for c in range(8):
                    bx, by, bz, wx, wy, wz = _corner(c, fx, fy, fz)
                    w = wz * wy * wx
                    row = _corner_row(x0 + bx, y0 + by, z0 + bz, r, h, mask, off)
                    flags[row] = 1
                    for f in range(F):
                        gbuf[row, f] += w * grad[n, lvl * F + f]

    # The Jacobian variants below are separate kernels on purpose: one kernel with a with_jac flag measured
    # ~7 % slower training steps on the cpu profile (neudon bench step, 2 cores).
    @njit(cache=True, inline="always")
    def _slope(xv, bound, r):
        """d pos / d x along one axis: res / (2 bound) inside the box, 0 where the input was clamped."""
        if xv >= -bound and xv <= bound:
            return np.float32(r) * (np.float32(0.5) / bound)
        return np.float32(0.0)

    @njit(cache=True, parallel=True)
    def _forward_jac(x, table, res, offsets, hashed, mask, bound, n_active, chunk, out, jac):
        N = x.shape[0]
        F = table.shape[1]
        n_chunks = (N + chunk - 1) // chunk
        for ch in prange(n_chunks):
            acc = np.zeros((F, 4), dtype=np.float32)
            lo = ch * chunk
            hi = min(N, lo + chunk)
            for lvl in range(n_active):
                r = res[lvl]
                h = hashed[lvl]
                off = offsets[lvl]
                for n in range(lo, hi):
                    x0, y0, z0, fx, fy, fz = _cell(x, n, bound, r)
                    sx, sy, sz = _slope(x[n, 0], bound, r), _slope(x[n, 1], bound, r), _slope(x[n, 2], bound, r)
                    acc[:, :] = 0.0
                    for c in range(8):
                        bx, by, bz, wx, wy, wz = _corner(c, fx, fy, fz)
                        w = wz * wy * wx
                        dwx, dwy, dwz = _dweights(bx, by, bz, wx, wy, wz, sx, sy, sz)
                        row = _corner_row(x0 + bx, y0 + by, z0 + bz, r, h, mask, off)
                        for f in range(F):
                            t = table[row, f]
                            acc[f, 0] += w * t
                            acc[f, 1] += dwx * t
                            acc[f, 2] += dwy * t
                            acc[f, 3] += dwz * t
                    for f in range(F):
                        out[n, lvl * F + f] = acc[f, 0]
                        jac[n, lvl * F + f, 0] = acc[f, 1]
                        jac[n, lvl * F + f, 1] = acc[f, 2]
                        jac[n, lvl * F + f, 2] = acc[f, 3]

    @njit(cache=True, parallel=True)
    def _backward_jac(x, grad, gjac, res, offsets, hashed, mask, bound, level_order, F, gbuf, flags):
        N = x.shape[0]
        for i in prange(level_order.shape[0]):
            lvl = level_order[i]
            r = res[lvl]
            h = hashed[lvl]
            off = offsets[lvl]
            for n in range(N):
                x0, y0, z0, fx, fy, fz = _cell(x, n, bound, r)
                sx, sy, sz = _slope(x[n, 0], bound, r), _slope(x[n, 1], bound, r), _slope(x[n, 2], bound, r)
                for c in range(8):
                    bx, by, bz, wx, wy, wz = _corner(c, fx, fy, fz)
                    w = wz * wy * wx
                    dwx, dwy, dwz = _dweights(bx, by, bz, wx, wy, wz, sx, sy, sz)
                    row = _corner_row(x0 + bx, y0 + by, z0 + bz, r, h, mask, off)
                    flags[row] = 1
                    for f in range(F):
                        j = lvl * F + f
                        gbuf[row, f] += w * grad[n, j] + dwx * gjac[n, j, 0] + dwy * gjac[n, j, 1] + dwz * gjac[n, j, 2]

    @njit(cache=True, parallel=True)
    def _count(flags, starts, ends, counts):
        for i in prange(starts.shape[0]):
            k = 0
            for row in range(starts[i], ends[i]):
                k += flags[row]
            counts[i] = k

    @njit(cache=True, parallel=True)
    def _compact(flags, gbuf, starts, ends, out_start, rows_out, vals_out):
        """Touched rows in ascending order with their sums; clears the accumulator behind itself."""
        F = gbuf.shape[1]
        for i in prange(starts.shape[0]):
            k = out_start[i]
            for row in range(starts[i], ends[i]):
                if flags[row]:
                    rows_out[k] = row
                    for f in range(F):
                        vals_out[k, f] = gbuf[row, f]
                        gbuf[row, f] = 0.0
                    flags[row] = 0
                    k += 1

    @njit(cache=True, parallel=True)
    def _adamw_rows(p, mom, rows, g, decay, one_m_b1, beta2, one_m_b2, eps, step_size, bc2_sqrt):
        """Decoupled AdamW on rows `rows` of p (moments side by side in `mom`), float32 like torch's."""
        F = p.shape[1]
        for i in prange(rows.shape[0]):
            r = rows[i]
            for f in range(F):
                gv = g[i, f]
                pv = p[r, f] * decay
                m = mom[r, f]
                m = m + one_m_b1 * (gv - m)
                v = mom[r, F + f] * beta2 + one_m_b2 * gv * gv
                denom = np.sqrt(v) / bc2_sqrt + eps
                p[r, f] = pv - step_size * (m / denom)
                mom[r, f] = m
                mom[r, F + f] = v


def usable(x: Tensor, table: Tensor) -> bool:
    """The kernels run for float32 CPU tensors whose input needs no gradient."""
    return (
        AVAILABLE
        and x.device.type == "cpu"
        and table.device.type == "cpu"
        and table.dtype == torch.float32
        and table.is_contiguous()
        and not (torch.is_grad_enabled() and x.requires_grad)
    )


def _level_order(n: int) -> np.ndarray:
    """0, n-1, 1, n-2, ...: numba splits a prange into contiguous blocks, this balances coarse and fine."""
    order = []
    lo, hi = 0, n - 1
    while lo <= hi:
        order.append(lo)
        if hi != lo:
            order.append(hi)
        lo, hi = lo + 1, hi - 1
    return np.asarray(order, dtype=np.int64)


class LevelMeta:
    """Per-level constants of a HashGrid as numpy arrays, plus its gradient accumulator and marks."""

    def __init__(self, grid) -> None:
        self.res = np.asarray(grid.resolutions, dtype=np.int64)
        self.offsets = np.asarray(grid._offsets.cpu().numpy(), dtype=np.int64)
        self.sizes = np.asarray(grid.sizes, dtype=np.int64)
        self.hashed = np.asarray(grid.hashed, dtype=np.bool_)
        self.mask = np.int64(2**grid.cfg.log2_table - 1)
        self.bound = np.float32(grid.cfg.bound)
        self.gbuf: np.ndarray | None = None
        self.flags: np.ndarray | None = None

    def scratch(self, rows: int, F: int) -> tuple[np.ndarray, np.ndarray]:
        if self.gbuf is None or self.gbuf.shape != (rows, F):
            self.gbuf = np.zeros((rows, F), dtype=np.float32)
            self.flags = np.zeros(rows, dtype=np.uint8)
        return self.gbuf, self.flags


def forward(meta: LevelMeta, x: Tensor, table: Tensor, n_active: int, out_dim: int) -> Tensor:
    xc = x.detach().contiguous()
    out = torch.zeros((x.shape[0], out_dim), dtype=torch.float32)
    _forward(xc.numpy(), table.detach().numpy(), meta.res, meta.offsets, meta.hashed, meta.mask, meta.bound,
             n_active, 2048, out.numpy())
    return out


def forward_jac(meta: LevelMeta, x: Tensor, table: Tensor, n_active: int, out_dim: int) -> tuple[Tensor, Tensor]:
    xc = x.detach().contiguous()
    out = torch.zeros((x.shape[0], out_dim), dtype=torch.float32)
    jac = torch.zeros((x.shape[0], out_dim, 3), dtype=torch.float32)
    _forward_jac(xc.numpy(), table.detach().numpy(), meta.res, meta.offsets, meta.hashed, meta.mask, meta.bound,
                 n_active, 1024, out.numpy(), jac.numpy())
    return out, jac


def table_grad(meta: LevelMeta, x: Tensor, grad: Tensor, n_active: int, rows: int, F: int,
               grad_jac: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """(distinct rows ascending, their summed gradients) of the table for output gradients `grad` (and of
    the spatial Jacobian, `grad_jac`, for `forward_with_jacobian`)."""
    gbuf, flags = meta.scratch(rows, F)
    order = _level_order(n_active)
    xn, gn = x.detach().contiguous().numpy(), grad.detach().contiguous().numpy()
    if grad_jac is None:
        _backward(xn, gn, meta.res, meta.offsets, meta.hashed, meta.mask, meta.bound, order, F, gbuf, flags)
    else:
        _backward_jac(xn, gn, grad_jac.detach().contiguous().numpy(), meta.res, meta.offsets, meta.hashed,
                      meta.mask, meta.bound, order, F, gbuf, flags)
    starts = meta.offsets[:n_active][order]
    ends = starts + meta.sizes[:n_active][order]
    counts = np.zeros(order.shape[0], dtype=np.int64)
    _count(flags, starts, ends, counts)
    # outputs ordered by level (= by row), each level written by the thread that scans it
    by_level = np.argsort(starts)
    out_start_sorted = np.concatenate([[0], np.cumsum(counts[by_level])[:-1]]).astype(np.int64)
    out_start = np.empty_like(out_start_sorted)
    out_start[by_level] = out_start_sorted
    total = int(counts.sum())
    rows_out = torch.empty(total, dtype=torch.long)
    vals_out = torch.empty((total, F), dtype=torch.float32)
    _compact(flags, gbuf, starts, ends, out_start, rows_out.numpy(), vals_out.numpy())
    return rows_out, vals_out


def adamw_rows(p: Tensor, moments: Tensor, rows: Tensor, g: Tensor, hyper, bc) -> bool:
    """In-place AdamW of `rows`; False (nothing done) where the kernel does not apply."""
    if not (AVAILABLE and p.device.type == "cpu" and p.dtype == torch.float32 and g.dtype == torch.float32
            and p.is_contiguous() and moments.is_contiguous()):
        return False
    lr, beta1, beta2, eps, wd = hyper
    step_size, bc2_sqrt = bc
    f32 = np.float32
    _adamw_rows(p.detach().view(p.shape[0], -1).numpy(), moments.numpy(), rows.contiguous().numpy(),
                g.reshape(g.shape[0], -1).contiguous().numpy(), f32(1 - lr * wd), f32(1 - beta1), f32(beta2), f32(1 - beta2), f32(eps),
                f32(step_size), f32(bc2_sqrt))
    return True


def _sparse_table_grad(ctx, grad: Tensor, grad_jac: Tensor | None) -> Tensor | None:
    """The table's coalesced sparse gradient for a KernelEncode / KernelEncodeJac backward."""
    from neudon_core.fields.hashgrid_sparse import sparse_rows

    (x,) = ctx.saved_tensors
    grid = ctx.grid
    if not ctx.needs_input_grad[1] or grid.n_active == 0:
        return None
    table = grid.table
    rows, vals = table_grad(grid._kernel_meta(), x, grad, grid.n_active, table.shape[0], table.shape[1], grad_jac)
    return sparse_rows(rows, vals, table.shape[0])


class KernelEncode(torch.autograd.Function):
    """Hash-grid features of points that need no input gradient; sparse, coalesced table gradient."""

    @staticmethod
    def forward(ctx, x: Tensor, table: Tensor, grid) -> Tensor:
        ctx.save_for_backward(x)
        ctx.grid = grid
        return forward(grid._kernel_meta(), x, table, grid.n_active, grid.out_dim)

    @staticmethod
    def backward(ctx, grad: Tensor):
        return None, _sparse_table_grad(ctx, grad, None), None


class KernelEncodeJac(torch.autograd.Function):
    """Features and their spatial Jacobian (treated as data w.r.t. x, as the torch path); sparse table gradient."""

    @staticmethod
    def forward(ctx, x: Tensor, table: Tensor, grid) -> tuple[Tensor, Tensor]:
        ctx.save_for_backward(x)
        ctx.grid = grid
        return forward_jac(grid._kernel_meta(), x, table, grid.n_active, grid.out_dim)

    @staticmethod
    def backward(ctx, grad: Tensor, grad_jac: Tensor):
        return None, _sparse_table_grad(ctx, grad, grad_jac), None


def threads() -> int:
    return int(numba.get_num_threads()) if AVAILABLE else 0
