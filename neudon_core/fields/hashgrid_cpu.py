"""Fused CPU kernels (numba) for the hash grid's hot path and the lazy AdamW row update.

Why: in plain torch on a CPU the fast path's floor is bookkeeping, not arithmetic: sorting every level's
corner rows to coalesce the table gradient, and gathering / scattering the touched rows of the parameter
and both moments for the optimiser (issue 2). Compiled loops remove both:
- forward: one pass computes every (level, point, corner) row and weight (vectorised integer maths), a
  second gathers; the rows and weights are kept for the backward, which so never repeats the maths;
- backward: the touched rows become a bitset (levels own disjoint rows and words, so threads split by
  level and never race); each corner's slot in the compact, row-sorted gradient is a rank in that bitset,
  so gradients are summed straight into the coalesced output, with no table-sized accumulator. Small
  tables, and batches with several corners per row, sum into a per-thread copy instead (`_dense_backward`);
- step: the optimiser updates those rows in place in one pass over parameter and moments.
Per-step arrays come from a `BufferPool` (no fresh page faults per step).

Scope: points that do not need an input gradient (ray samples, numerical-gradient taps). Anything that
needs d/dx or double backward takes the differentiable torch path in `hashgrid_sparse`. The index and
weight arithmetic repeats `HashGrid._fast_weights` in float32, in the same order, so both paths pick the
same corners. Kernels compile once and are cached on disk (numba `cache=True`).
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import torch
from torch import Tensor

from neudon_core.fields.buffers import BufferPool

try:  # numba is a dependency; the torch path stays correct without it
    import numba
    from numba import njit, prange, types
    from llvmlite import ir
    from numba.extending import intrinsic

    AVAILABLE = os.environ.get("NEUDON_CPU_KERNELS", "1") != "0"
    if "NUMBA_THREADING_LAYER" not in os.environ:  # OpenMP (torch ships it) before TBB: no version warning
        numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False

P1, P2 = 2654435761, 805459861
_AHEAD = 4  # gather / backward: prefetch the corner rows of the point this many ahead (3..24 tried: 3-6 best)
_AHEAD_ROWS = 16  # optimiser step: prefetch the row this many ahead (4, 16, 32, 64: 16 and up equal)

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

    @njit(cache=True, inline="always")
    def _slope(xv, bound, r):
        """d pos / d x along one axis: res / (2 bound) inside the box, 0 where the input was clamped."""
        if xv >= -bound and xv <= bound:
            return np.float32(r) * (np.float32(0.5) / bound)
        return np.float32(0.0)

    @intrinsic
    def _popcount(typingctx, v):
        """Set bits of a uint64 (LLVM's ctpop: one instruction where the CPU has it)."""
        if v != types.uint64:
            return None

        def codegen(context, builder, signature, args):
            fn = builder.module.declare_intrinsic("llvm.ctpop", [args[0].type])
            return builder.call(fn, args)

        return types.uint64(types.uint64), codegen

    @intrinsic
    def _prefetch_row(typingctx, arr, i):
        """Hint the CPU to fetch row i of a C-contiguous 2-D array (llvm.prefetch): random rows known ahead
        of time are otherwise fetched one dependent miss at a time."""
        if not (isinstance(arr, types.Array) and arr.ndim == 2 and isinstance(i, types.Integer)):
            return None

        def codegen(context, builder, signature, args):
            a = context.make_array(signature.args[0])(context, builder, args[0])
            row = context.cast(builder, args[1], signature.args[1], types.intp)
            offset = builder.mul(row, builder.extract_value(a.strides, 0))
            i8p = ir.IntType(8).as_pointer()
            addr = builder.inttoptr(builder.add(builder.ptrtoint(a.data, ir.IntType(64)), offset), i8p)
            i32 = ir.IntType(32)
            fn = builder.module.declare_intrinsic("llvm.prefetch", fnty=ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]))
            builder.call(fn, [addr, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])  # read, keep, data
            return context.get_dummy_value()

        return types.none(arr, i), codegen

    @njit(cache=True, inline="always")
    def _prefetch_corners(arr, idx, lvl, n, end):
        """Prefetch the rows arr[idx[lvl, n + _AHEAD, c]] of the 8 corners of the point _AHEAD ahead."""
        if n + _AHEAD < end:
            for c in range(8):
                _prefetch_row(arr, idx[lvl, n + _AHEAD, c])

    # -- forward: corner rows and weights in one vectorisable pass, then the gather ------------------------
    # (split because one fused loop that hashes and gathers per point is slower: the gather's loads stall the
    # index maths; examples/design-notes.md)
    @njit(cache=True, parallel=True)
    def _rows_weights(x, res, offsets, hashed, mask, bound, n_active, rows, w):
        for n in prange(x.shape[0]):
            for lvl in range(n_active):
                r = res[lvl]
                x0, y0, z0, fx, fy, fz = _cell(x, n, bound, r)
                for c in range(8):
                    bx, by, bz, wx, wy, wz = _corner(c, fx, fy, fz)
                    w[lvl, n, c] = wz * wy * wx
                    rows[lvl, n, c] = _corner_row(x0 + bx, y0 + by, z0 + bz, r, hashed[lvl], mask, offsets[lvl])

    @njit(cache=True, parallel=True)
    def _rows_weights_jac(x, res, offsets, hashed, mask, bound, n_active, rows, w):
        """As `_rows_weights`, with w[..., 1:4] = d weight / d x (the spatial Jacobian's weights)."""
        for n in prange(x.shape[0]):
            for lvl in range(n_active):
                r = res[lvl]
                x0, y0, z0, fx, fy, fz = _cell(x, n, bound, r)
                sx, sy, sz = _slope(x[n, 0], bound, r), _slope(x[n, 1], bound, r), _slope(x[n, 2], bound, r)
                for c in range(8):
                    bx, by, bz, wx, wy, wz = _corner(c, fx, fy, fz)
                    dwx, dwy, dwz = _dweights(bx, by, bz, wx, wy, wz, sx, sy, sz)
                    w[lvl, n, c, 0] = wz * wy * wx
                    w[lvl, n, c, 1] = dwx
                    w[lvl, n, c, 2] = dwy
                    w[lvl, n, c, 3] = dwz
                    rows[lvl, n, c] = _corner_row(x0 + bx, y0 + by, z0 + bz, r, hashed[lvl], mask, offsets[lvl])

    @njit(cache=True, parallel=True)
    def _gather(rows, w, table, chunk, out):
        La, N, _ = rows.shape
        F = table.shape[1]
        for ch in prange((N + chunk - 1) // chunk):
            hi = min(N, ch * chunk + chunk)
            for lvl in range(La):  # level-major inside a chunk: one level's rows stay in cache
                for n in range(ch * chunk, hi):
                    _prefetch_corners(table, rows, lvl, n, hi)
                    for f in range(F):
                        s = np.float32(0.0)
                        for c in range(8):
                            s += w[lvl, n, c] * table[rows[lvl, n, c], f]
                        out[n, lvl * F + f] = s

    @njit(cache=True, parallel=True)
    def _gather_jac(rows, w, table, chunk, out, jac):
        La, N, _ = rows.shape
        F = table.shape[1]
        for ch in prange((N + chunk - 1) // chunk):
            hi = min(N, ch * chunk + chunk)
            for lvl in range(La):
                for n in range(ch * chunk, hi):
                    _prefetch_corners(table, rows, lvl, n, hi)
                    for f in range(F):
                        s0 = s1 = s2 = s3 = np.float32(0.0)
                        for c in range(8):
                            t = table[rows[lvl, n, c], f]
                            s0 += w[lvl, n, c, 0] * t
                            s1 += w[lvl, n, c, 1] * t
                            s2 += w[lvl, n, c, 2] * t
                            s3 += w[lvl, n, c, 3] * t
                        j = lvl * F + f
                        out[n, j] = s0
                        jac[n, j, 0] = s1
                        jac[n, j, 1] = s2
                        jac[n, j, 2] = s3

    # -- backward: the touched rows as a bitset, the gradient summed straight into its compact rows --------
    # Each level owns its rows and its bitset words, so threads split by level and never race. The bitset
    # (1 bit per table row, ~1 MB at the paper size) stays in cache; a corner's slot in the compact output
    # is the count of set bits below it (a per-word prefix plus one popcount), so there is no table-sized
    # accumulator to scatter into, compact, and clear.
    @njit(cache=True, parallel=True)
    def _mark_rank(rows, level_order, offsets, word_off, n_words, bits, counts):
        """Set the bit of every corner row; bits[k, 1] = set bits of the level before word k; counts per level."""
        N = rows.shape[1]
        for i in prange(level_order.shape[0]):
            lvl = level_order[i]
            off = offsets[lvl]
            wo = word_off[lvl]
            for n in range(N):
                for c in range(8):
                    local = np.int64(rows[lvl, n, c]) - off
                    bits[wo + (local >> 6), 0] |= np.uint64(1) << np.uint64(local & 63)
            s = np.uint64(0)
            for k in range(wo, wo + n_words[lvl]):
                bits[k, 1] = s
                s += _popcount(bits[k, 0])
            counts[lvl] = np.int64(s)

    @njit(cache=True, inline="always")
    def _emit(bits, off, wo, nw, b0, rows_out):
        """The level's touched rows, ascending, into rows_out[b0:]; returns the end of the level's slots."""
        k = b0
        for wi in range(nw):
            word = bits[wo + wi, 0]
            while word != np.uint64(0):
                low = word & (~word + np.uint64(1))
                rows_out[k] = off + wi * 64 + np.int64(_popcount(low - np.uint64(1)))
                k += 1
                word ^= low
        return k

    @njit(cache=True, inline="always")
    def _slot(bits, row, off, wo, b0):
        local = np.int64(row) - off
        k = wo + (local >> 6)
        below = bits[k, 0] & ((np.uint64(1) << np.uint64(local & 63)) - np.uint64(1))
        return b0 + np.int64(bits[k, 1]) + np.int64(_popcount(below))

    @njit(cache=True, inline="always")
    def _prefetch_slots(vals, bits, rows, lvl, n, end, off, wo, b0):
        """Prefetch the output rows of the 8 corners of the point _AHEAD ahead."""
        if n + _AHEAD < end:
            for c in range(8):
                _prefetch_row(vals, _slot(bits, rows[lvl, n + _AHEAD, c], off, wo, b0))

    @njit(cache=True, inline="always")
    def _begin_level(bits, off, wo, nw, b0, rows_out, vals):
        """The level's output rows listed (ascending) and its value rows zeroed, before the adds."""
        end = _emit(bits, off, wo, nw, b0, rows_out)
        vals[b0:end] = 0.0

    @njit(cache=True, parallel=True)
    def _scatter(rows, w, grad, level_order, offsets, word_off, n_words, bits, base, rows_out, vals):
        N = rows.shape[1]
        F = vals.shape[1]
        for i in prange(level_order.shape[0]):
            lvl = level_order[i]
            off, wo, b0 = offsets[lvl], word_off[lvl], base[lvl]
            _begin_level(bits, off, wo, n_words[lvl], b0, rows_out, vals)
            for n in range(N):
                _prefetch_slots(vals, bits, rows, lvl, n, N, off, wo, b0)
                for c in range(8):
                    k = _slot(bits, rows[lvl, n, c], off, wo, b0)
                    wc = w[lvl, n, c]
                    for f in range(F):
                        vals[k, f] += wc * grad[n, lvl * F + f]
            bits[wo : wo + n_words[lvl], 0] = 0  # marks cleared behind the level

    # -- backward into a dense accumulator per thread (small tables, many corners a row: _dense_backward) --
    # Where a thread's copy of the whole table fits in cache, summing into it is cheaper than ranking every
    # corner in the bitset; threads split the points (not the levels: 5 levels balance badly over 2 threads),
    # and the touched rows are kept per thread as bytes, so the same rows as the bitset path come out.
    @njit(cache=True, parallel=True)
    def _scatter_dense(rows, w, grad, acc, touched):
        La, N, _ = rows.shape
        T, _, F = acc.shape
        per = (N + T - 1) // T
        for t in prange(T):
            acc[t] = 0.0
            touched[t] = 0
            lo, hi = t * per, min(N, t * per + per)
            for lvl in range(La):
                for n in range(lo, hi):
                    for c in range(8):
                        r = rows[lvl, n, c]
                        wc = w[lvl, n, c]
                        touched[t, r] = 1
                        for f in range(F):
                            acc[t, r, f] += wc * grad[n, lvl * F + f]

    @njit(cache=True, parallel=True)
    def _compact_dense(acc, touched, rows_out, vals, block):
        """The touched rows ascending and their gradients summed over the threads' copies; returns the count.
        Two passes over blocks of rows (count, then write at the block's prefix), both parallel."""
        T, R, F = acc.shape
        nb = (R + block - 1) // block
        cnt = np.zeros(nb + 1, np.int64)
        for b in prange(nb):
            c = 0
            for r in range(b * block, min(R, b * block + block)):
                hit = 0
                for t in range(T):
                    hit |= touched[t, r]
                c += hit
            cnt[b + 1] = c
        for b in range(nb):
            cnt[b + 1] += cnt[b]
        for b in prange(nb):
            k = cnt[b]
            for r in range(b * block, min(R, b * block + block)):
                hit = 0
                for t in range(T):
                    hit |= touched[t, r]
                if hit:
                    rows_out[k] = r
                    for f in range(F):
                        s = np.float32(0.0)
                        for t in range(T):
                            s += acc[t, r, f]
                        vals[k, f] = s
                    k += 1
        return cnt[nb]

    # A kernel of its own rather than a flag of `_scatter` (as `_gather_jac`, `_rows_weights_jac`): the
    # weights have another rank, and the plain backward stays free of the Jacobian's loads.
    @njit(cache=True, parallel=True)
    def _scatter_jac(rows, w, grad, gjac, level_order, offsets, word_off, n_words, bits, base, rows_out, vals):
        N = rows.shape[1]
        F = vals.shape[1]
        for i in prange(level_order.shape[0]):
            lvl = level_order[i]
            off, wo, b0 = offsets[lvl], word_off[lvl], base[lvl]
            _begin_level(bits, off, wo, n_words[lvl], b0, rows_out, vals)
            for n in range(N):
                _prefetch_slots(vals, bits, rows, lvl, n, N, off, wo, b0)
                for c in range(8):
                    k = _slot(bits, rows[lvl, n, c], off, wo, b0)
                    w0, w1, w2, w3 = w[lvl, n, c, 0], w[lvl, n, c, 1], w[lvl, n, c, 2], w[lvl, n, c, 3]
                    for f in range(F):
                        j = lvl * F + f
                        vals[k, f] += w0 * grad[n, j] + w1 * gjac[n, j, 0] + w2 * gjac[n, j, 1] + w3 * gjac[n, j, 2]
            bits[wo : wo + n_words[lvl], 0] = 0  # marks cleared behind the level

    @njit(cache=True, parallel=True)
    def _increasing(r):
        bad = 0
        for i in prange(1, r.shape[0]):
            if r[i] <= r[i - 1]:
                bad += 1
        return bad == 0

    @njit(cache=True, parallel=True)
    def _adamw_rows(p, mom, rows, g, decay, one_m_b1, beta2, one_m_b2, eps, step_size, bc2_sqrt):
        """Decoupled AdamW on rows `rows` of p (moments side by side in `mom`), float32 like torch's."""
        F = p.shape[1]
        R = rows.shape[0]
        for i in prange(R):
            if i + _AHEAD_ROWS < R:
                _prefetch_row(p, rows[i + _AHEAD_ROWS])
                _prefetch_row(mom, rows[i + _AHEAD_ROWS])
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


    @njit(cache=True)
    def _merge_rows(ra, va, rb, vb, out_r, out_v):
        """Union of two ascending row lists with their values summed where both have a row -> its length."""
        i = j = k = 0
        na, nb, F = ra.shape[0], rb.shape[0], va.shape[1]
        while i < na or j < nb:
            if j >= nb or (i < na and ra[i] < rb[j]):
                out_r[k] = ra[i]
                for f in range(F):
                    out_v[k, f] = va[i, f]
                i += 1
            elif i >= na or rb[j] < ra[i]:
                out_r[k] = rb[j]
                for f in range(F):
                    out_v[k, f] = vb[j, f]
                j += 1
            else:
                out_r[k] = ra[i]
                for f in range(F):
                    out_v[k, f] = va[i, f] + vb[j, f]
                i += 1
                j += 1
            k += 1
        return k

    @njit(cache=True)
    def _probe(a, b):
        _prefetch_row(a, 1)
        return _popcount(b[0])


_ready: bool | None = None


def ready() -> bool:
    """Whether the kernels compile here: the LLVM intrinsics they use (ctpop, prefetch) are checked once, and
    a numba / llvmlite that rejects them switches to the torch path with a warning instead of failing."""
    global _ready, AVAILABLE
    if not AVAILABLE:  # (tests and `bench encoding` switch the kernels off through AVAILABLE)
        return False
    if _ready is None:
        try:
            _ready = int(_probe(np.zeros((2, 2), np.float32), np.full(1, 7, np.uint64))) == 3
        except Exception as e:  # pragma: no cover - depends on the installed numba / llvmlite
            warnings.warn(f"neudon: hash-grid CPU kernels disabled, numba could not build them ({e})")
            _ready = False
        AVAILABLE = _ready
    return _ready


def usable(x: Tensor, table: Tensor) -> bool:
    """The kernels run for float32 CPU tensors whose input needs no gradient."""
    return (
        ready()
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


_NO_GRAD_CHUNK = 16384  # points per pass when nothing is kept for a backward (mesh extraction): bounded scratch
# The plain backward sums into a per-thread copy of the table (`_scatter_dense`) where the copy is small
# (the proposal and background grids: 4.9 vs 9.6 ms a call at the cpu profile's first proposal, 66k x 2
# rows, 33k points) or where the batch's corners outnumber the rows enough to pay for zeroing and
# compacting a copy of at most _DENSE_CAP values (stage 1's 82k taps on the cpu profile's geometry grid:
# 35.6 vs 42.8 ms); elsewhere the bitset ranks cost less (stage 2's 16k samples on that grid: 13.5 vs 9.1
# ms; paper-size tables). 2 threads, AMD EPYC. The dense sum's order depends on the thread count (as
# torch's own reductions do); the bitset path's does not.
_DENSE_MAX = 1 << 18  # table values (rows x F) always summed densely
_DENSE_CAP = 1 << 21  # table values up to which a dense sum is taken for a batch with many corners
_DENSE_CORNERS = 4  # corners per table row above which it is
_DENSE_BYTES = 32 << 20  # at most this much for all threads' copies of a table
_COMPACT_BLOCK = 8192  # rows per block of the compaction
_GATHER_CHUNK = 512  # points per level-major block of the gather (the best of 256..8192: examples/design-notes.md)


class LevelMeta:
    """Per-level constants of a HashGrid as numpy arrays, the touched-row bitset and the buffer pool."""

    def __init__(self, grid) -> None:
        self.res = np.asarray(grid.resolutions, dtype=np.int64)
        self.offsets = np.asarray(grid._offsets.cpu().numpy(), dtype=np.int64)
        self.sizes = np.asarray(grid.sizes, dtype=np.int64)
        self.hashed = np.asarray(grid.hashed, dtype=np.bool_)
        self.mask = np.int64(2**grid.cfg.log2_table - 1)
        self.bound = np.float32(grid.cfg.bound)
        self.n_words = (self.sizes + 63) // 64  # each level's bits start on a word of their own
        self.word_off = np.concatenate([[0], np.cumsum(self.n_words)[:-1]]).astype(np.int64)
        self.bits = np.zeros((int(self.n_words.sum()), 2), dtype=np.uint64)  # (marks, set bits before the word)
        self.n_rows, self.n_features = int(self.sizes.sum()), int(grid.cfg.n_features)
        self.index_dtype = torch.int32 if self.n_rows < 2**31 else torch.int64
        self.pool = BufferPool()
        self._acc = self._touched = None

    def dense_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        """One accumulator (rows, F) and one touched-row byte array per numba thread (zeroed by the kernel)."""
        t = max(1, threads())
        if self._acc is None or self._acc.shape[0] != t:
            self._acc = np.zeros((t, self.n_rows, self.n_features), np.float32)
            self._touched = np.zeros((t, self.n_rows), np.uint8)
        return self._acc, self._touched


def encode(meta: LevelMeta, x: Tensor, table: Tensor, n_active: int, out_dim: int, keep: bool, jac: bool = False):
    """(features, Jacobian or None, corner rows, weights): rows (La, N, 8) and weights (La, N, 8[, 4]) are
    returned (for the backward) when `keep`; otherwise points go through in bounded chunks and both are None."""
    xn = x.detach().contiguous().numpy()
    tab = table.detach().numpy()
    N, F = xn.shape[0], tab.shape[1]
    k = 4 if jac else 1  # weights per corner: trilinear, plus d / dx, dy, dz for the Jacobian
    new = meta.pool.take if keep else torch.empty  # (no-grad callers such as mesh extraction may keep outputs)
    out = new((N, out_dim), dtype=torch.float32)
    jt = new((N, out_dim, 3), dtype=torch.float32) if jac else None
    if n_active * F < out_dim:  # coarse-to-fine: masked levels read as zeros
        out[:, n_active * F :] = 0
        if jt is not None:
            jt[:, n_active * F :] = 0
    chunk = max(1, N if keep else min(N, _NO_GRAD_CHUNK))
    rows = meta.pool.take((n_active * chunk * 8,), meta.index_dtype)
    w = meta.pool.take((n_active * chunk * 8 * k,), torch.float32)
    rn, wn, on = rows.numpy(), w.numpy(), out.numpy()
    w_shape = (8, 4) if jac else (8,)
    for lo in range(0, N, chunk):
        n = min(chunk, N - lo)
        r = rn[: n_active * n * 8].reshape(n_active, n, 8)
        ww = wn[: r.size * k].reshape(n_active, n, *w_shape)
        args = (xn[lo : lo + n], meta.res, meta.offsets, meta.hashed, meta.mask, meta.bound, n_active, r, ww)
        if jac:
            _rows_weights_jac(*args)
            _gather_jac(r, ww, tab, _GATHER_CHUNK, on[lo : lo + n], jt.numpy()[lo : lo + n])
        else:
            _rows_weights(*args)
            _gather(r, ww, tab, _GATHER_CHUNK, on[lo : lo + n])
    if not keep:
        return out, jt, None, None
    return out, jt, rows[: n_active * N * 8].view(n_active, N, 8), w[: n_active * N * 8 * k].view(n_active, N, *w_shape)


def increasing(rows: Tensor) -> bool:
    """Whether a 1-D int64 CPU tensor is strictly increasing (a coalesced gradient's rows), in one pass."""
    return rows.numel() < 2 or bool(_increasing(rows.contiguous().numpy()))


def _dense_backward(values: int, corners: int, n_rows: int) -> bool:
    if values * max(1, threads()) * 4 > _DENSE_BYTES:
        return False
    return values <= _DENSE_MAX or (values <= _DENSE_CAP and corners >= _DENSE_CORNERS * n_rows)


def table_grad(meta: LevelMeta, rows: Tensor, w: Tensor, grad: Tensor, F: int,
               grad_jac: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """(distinct rows ascending, their summed gradients) of the table for output gradients `grad` (and of
    the spatial Jacobian, `grad_jac`), from the corner rows and weights `encode` kept."""
    La = rows.shape[0]
    rn, wn = rows.numpy(), w.numpy()
    if grad_jac is None and _dense_backward(meta.n_rows * F, rows.numel(), meta.n_rows):
        acc, touched = meta.dense_buffers()
        rows_out = meta.pool.take((meta.n_rows,), torch.long)
        vals = meta.pool.take((meta.n_rows, F), torch.float32)
        _scatter_dense(rn, wn, grad.detach().contiguous().numpy(), acc, touched)
        k = int(_compact_dense(acc, touched, rows_out.numpy(), vals.numpy(), _COMPACT_BLOCK))
        return rows_out[:k], vals[:k]
    order = _level_order(La)
    counts = np.zeros(La, dtype=np.int64)
    bits = meta.bits
    try:
        _mark_rank(rn, order, meta.offsets, meta.word_off, meta.n_words, bits, counts)
        base = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)  # levels own ascending row ranges
        total = int(counts.sum())
        rows_out = meta.pool.take((total,), torch.long)
        vals = meta.pool.take((total, F), torch.float32)
        gn = grad.detach().contiguous().numpy()
        common = (order, meta.offsets, meta.word_off, meta.n_words, bits, base, rows_out.numpy(), vals.numpy())
        if grad_jac is None:
            _scatter(rn, wn, gn, *common)
        else:
            _scatter_jac(rn, wn, gn, grad_jac.detach().contiguous().numpy(), *common)
    except BaseException:  # never leave marks behind for the next backward (e.g. Ctrl-C between kernels)
        bits[:, 0] = 0
        raise
    return rows_out, vals


def merge_rows(ra: Tensor, va: Tensor, rb: Tensor, vb: Tensor, pool=None) -> tuple[Tensor, Tensor]:
    """(union of the ascending int64 rows ra, rb; their values (n, F) summed): a coalesced sparse add in one
    pass, where torch's add of two coalesced sparse CPU tensors costs ~15 ms at the cpu profile's table.
    `pool`: a BufferPool for the outputs (no page faults on fresh memory every step)."""
    take = (lambda shape, dtype: torch.empty(shape, dtype=dtype)) if pool is None else pool.take
    out_r = take((ra.numel() + rb.numel(),), torch.long)
    out_v = take((out_r.numel(), va.shape[1]), va.dtype)
    n = _merge_rows(ra.contiguous().numpy(), va.contiguous().numpy(), rb.contiguous().numpy(),
                    vb.contiguous().numpy(), out_r.numpy(), out_v.numpy())
    return out_r[:n], out_v[:n]


def adamw_rows(p: Tensor, moments: Tensor, rows: Tensor, g: Tensor, hyper, bc) -> bool:
    """In-place AdamW of `rows`; False (nothing done) where the kernel does not apply."""
    if not (ready() and p.device.type == "cpu" and p.dtype == torch.float32 and g.dtype == torch.float32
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

    if not ctx.needs_input_grad[1] or not ctx.saved_tensors:
        return None
    rows, w = ctx.saved_tensors
    n_rows, F = ctx.table_shape
    rows_out, vals = table_grad(ctx.grid._kernel_meta(), rows, w, grad, F, grad_jac)
    return sparse_rows(rows_out, vals, n_rows)


class KernelEncode(torch.autograd.Function):
    """Hash-grid features of points that need no input gradient; sparse, coalesced table gradient.
    `keep`: a table gradient will be wanted, so keep the corner rows and weights for the backward."""

    @staticmethod
    def forward(ctx, x: Tensor, table: Tensor, grid, keep: bool) -> Tensor:
        out, _, rows, w = encode(grid._kernel_meta(), x, table, grid.n_active, grid.out_dim, keep)
        if keep:
            ctx.save_for_backward(rows, w)
        ctx.grid, ctx.table_shape = grid, tuple(table.shape)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        return None, _sparse_table_grad(ctx, grad, None), None, None


class KernelEncodeJac(torch.autograd.Function):
    """Features and their spatial Jacobian (treated as data w.r.t. x, as the torch path); sparse table gradient."""

    @staticmethod
    def forward(ctx, x: Tensor, table: Tensor, grid, keep: bool) -> tuple[Tensor, Tensor]:
        out, jac, rows, w = encode(grid._kernel_meta(), x, table, grid.n_active, grid.out_dim, keep, jac=True)
        if keep:
            ctx.save_for_backward(rows, w)
        ctx.grid, ctx.table_shape = grid, tuple(table.shape)
        return out, jac

    @staticmethod
    def backward(ctx, grad: Tensor, grad_jac: Tensor):
        return None, _sparse_table_grad(ctx, grad, grad_jac), None, None


def threads() -> int:
    return int(numba.get_num_threads()) if AVAILABLE else 0
