"""The hash grid's fast path: trilinear gathers whose table gradient holds only the rows a batch touched.

Why this shape: on a CPU the cost of a paper-size grid step is memory traffic, not arithmetic. So
- everything runs level by level (one level's table slice, 16 MB at 2^19 x 8, stays in the last-level
  cache, where the interleaved (point, level) order of the plain version walks all 268 MB at random);
- the table gradient of a level is a sorted-row sparse matrix product (sort the corner rows once, then one
  CSR x dense product sums every corner's contribution), instead of a random scatter-add of 8 x N rows;
- the result is a coalesced `torch.sparse_coo_tensor`: nothing of the table's size is zeroed, filled, or
  read by the optimiser (`neudon_core.optim.LazyAdamW` updates just those rows).
Gradients w.r.t. the interpolation weights are built from differentiable ops (a gather with a sparse
gradient), so input gradients and double backward (autograd of the analytic normal) work; the table
gradient itself is not differentiable again (nothing in training needs a Hessian w.r.t. the table).
All of it is plain torch. The CSR products hold columns that repeat or come unsorted within a row (a cell's
corners hashed onto one row; an unstable sort): MKL sums such entries, and tests check it here, but cuSPARSE
documents CSR as sorted and duplicate-free. So off the CPU the same sums are gathers and `index_add_`, whose
semantics hold for any index; `PORTABLE = True` runs those on a CPU too (tests, `neudon bench parity`).
"""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

# CSR x dense products are all we use of the beta sparse-CSR API, and tests cover them.
warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta state")


PORTABLE: bool | None = None  # None: CSR products on a CPU, gathers and index_add_ elsewhere; True / False force


def portable(t: Tensor) -> bool:
    return PORTABLE if PORTABLE is not None else t.device.type != "cpu"


def _segments(idx: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Sort `idx`: (distinct rows ascending, order that sorts idx, CSR row pointer of the groups)."""
    srt, order = torch.sort(idx)
    rows, counts = torch.unique_consecutive(srt, return_counts=True)
    crow = torch.zeros(rows.numel() + 1, dtype=torch.long, device=idx.device)
    torch.cumsum(counts, 0, out=crow[1:])
    return rows, order, crow


def sum_rows(idx: Tensor, values: Tensor) -> tuple[Tensor, Tensor]:
    """(distinct idx ascending, per-row sums of `values` (M, F)): a coalesce without a random scatter."""
    if portable(values):
        rows, inv = torch.unique(idx, sorted=True, return_inverse=True)
        return rows, values.new_zeros((rows.numel(), values.shape[1])).index_add_(0, inv, values)
    rows, order, crow = _segments(idx)
    ones = torch.ones(order.numel(), dtype=values.dtype, device=values.device)
    a = torch.sparse_csr_tensor(crow, order, ones, (rows.numel(), idx.numel()), check_invariants=False)
    return rows, a @ values


def sparse_rows(rows: Tensor, values: Tensor, n_rows: int) -> Tensor:
    """A coalesced sparse (n_rows, F) gradient from distinct ascending rows and their values."""
    return torch.sparse_coo_tensor(
        rows[None], values, (n_rows, values.shape[1]), is_coalesced=True, check_invariants=False
    )


class _RowGather(torch.autograd.Function):
    @staticmethod
    def forward(ctx, table: Tensor, idx: Tensor) -> Tensor:
        ctx.save_for_backward(idx)
        ctx.n_rows = table.shape[0]
        return table.index_select(0, idx)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (idx,) = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None
        with torch.no_grad():
            rows, summed = sum_rows(idx, grad.contiguous())
        return sparse_rows(rows, summed, ctx.n_rows), None


def row_gather(table: Tensor, idx: Tensor) -> Tensor:
    """`table[idx]` for a 2-D table and 1-D int64 idx, with a sparse (touched rows only) table gradient."""
    return _RowGather.apply(table, idx)


class _Interp(torch.autograd.Function):
    """out[l, n, k] = sum_c W[l, n, c, k] * table[idx[l, n, c]]: K weighted sums over the 8 cell corners."""

    @staticmethod
    def forward(ctx, table: Tensor, weights: Tensor, idx: Tensor) -> Tensor:
        La, N, _, K = weights.shape
        F = table.shape[1]
        if K == 1 and not portable(table):  # one CSR x dense product for all levels: no (N, 8, F) gathered copy
            crow = torch.arange(0, La * N * 8 + 1, 8, device=idx.device)
            a = torch.sparse_csr_tensor(
                crow, idx.reshape(-1), weights.reshape(-1), (La * N, table.shape[0]), check_invariants=False
            )
            out = (a @ table).view(La, N, 1, F)
        else:
            out = table.new_empty((La, N, K, F))
            for lvl in range(La):
                g = table.index_select(0, idx[lvl].reshape(-1)).view(N, 8, F)
                torch.bmm(weights[lvl].transpose(1, 2), g, out=out[lvl])  # (N, K, 8) @ (N, 8, F)
        ctx.save_for_backward(table, weights, idx)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        table, weights, idx = ctx.saved_tensors
        La, N, _, K = weights.shape
        F = table.shape[1]
        grad_table = grad_w = None
        if ctx.needs_input_grad[0]:
            with torch.no_grad():
                grad = grad.contiguous()
                if portable(table):
                    grad_table = _table_grad_portable(table, weights, idx, grad)
                else:
                    grad_table = _table_grad_csr(table, weights, idx, grad)
        if ctx.needs_input_grad[1]:
            # differentiable (for double backward): d out / d W[l, n, c, k] = table[idx[l, n, c]] . grad[l, n, k]
            g = row_gather(table, idx.reshape(-1)).view(La * N, 8, F)
            grad_w = torch.bmm(g, grad.reshape(La * N, K, F).transpose(1, 2)).view(La, N, 8, K)
        return grad_table, grad_w, None


def _table_grad_portable(table: Tensor, weights: Tensor, idx: Tensor, grad: Tensor) -> Tensor:
    """Corner (n, c) adds sum_k W[n, c, k] * grad[n, k] to its row: one bmm and one sum_rows per level."""
    La, N = weights.shape[:2]
    F = table.shape[1]
    rows, vals = [], []
    for lvl in range(La):
        contrib = torch.bmm(weights[lvl], grad[lvl]).reshape(N * 8, F)  # (N, 8, K) @ (N, K, F)
        r, v = sum_rows(idx[lvl].reshape(-1), contrib)  # the portable branch: unique + index_add_
        rows.append(r)
        vals.append(v)
    return sparse_rows(torch.cat(rows), torch.cat(vals), table.shape[0])


def _table_grad_csr(table: Tensor, weights: Tensor, idx: Tensor, grad: Tensor) -> Tensor:
    """Per level one CSR x dense product over the corner rows sorted once (the CPU's: MKL, cache-friendly)."""
    La, N, _, K = weights.shape
    F = table.shape[1]
    segs = [_segments(idx[lvl].reshape(-1)) for lvl in range(La)]
    rows = torch.cat([seg[0] for seg in segs])
    vals = grad.new_empty((rows.numel(), F))
    start = 0
    for lvl, (r, order, crow) in enumerate(segs):
        # corner entry (n, c) contributes sum_k W[n, c, k] * grad[n, k]: K CSR entries per corner
        if K == 1:
            cols = order // 8
        else:
            cols = (((order // 8) * K)[:, None] + torch.arange(K, device=idx.device)).reshape(-1)
        w = weights[lvl].reshape(N * 8, K).index_select(0, order).reshape(-1)
        a = torch.sparse_csr_tensor(crow * K, cols, w, (r.numel(), N * K), check_invariants=False)
        torch.mm(a, grad[lvl].reshape(N * K, F), out=vals[start : start + r.numel()])
        start += r.numel()
    return sparse_rows(rows, vals, table.shape[0])


def interpolate(table: Tensor, weights: Tensor, idx: Tensor) -> Tensor:
    """(La, N, 8, K) weights and (La, N, 8) global rows -> (La, N, K, F); sparse table gradient."""
    return _Interp.apply(table, weights, idx)
