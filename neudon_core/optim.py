"""AdamW that updates only the hash-grid rows a batch touched (lazy AdamW), and plain AdamW for the rest.

Semantics, per parameter:
- Dense gradient: standard decoupled AdamW (Loshchilov & Hutter), bit-for-bit the update of
  `torch.optim.AdamW` (single-tensor path) with the same hyper-parameters.
- Sparse gradient (`torch.sparse_coo_tensor`, e.g. from `HashGrid(impl="fast")`): only the rows present in
  the gradient are updated. For those rows the update is AdamW's (weight decay, moments, bias correction;
  on CPU a fused kernel, `fields.hashgrid_cpu`, does it in one pass, equal to torch's float32 ops to an
  ulp). Rows absent from the gradient are left alone: their weights are NOT decayed and their moments are
  NOT decayed (the instant-ngp / tiny-cuda-nn and `torch.optim.SparseAdam` convention). Bias correction
  uses the parameter's step count (one per `step()` in which it had a gradient), not a per-row count,
  again as tiny-cuda-nn and SparseAdam do. A row present with an all-zero gradient counts as touched.
Why: a paper-size table has 67M entries and a batch touches a few percent of them; the dense update costs
more than the rest of the step (METHOD.md, issue 2).

State is tensors only (`step`, and `exp_avg`, `exp_avg_sq` for dense parameters or `moments` = both side by
side, `(rows, 2F)`, for sparse-gradient tables), so `state_dict()` saves with `torch.save` and loads
with `torch.load(weights_only=True)`; a resumed optimizer continues bit-identically.
"""

from __future__ import annotations

from typing import Iterable

import torch
from torch import Tensor

from neudon_core.fields import hashgrid_cpu
from neudon_core.fields.hashgrid_sparse import sum_rows


def _increasing(rows: Tensor) -> bool:
    if rows.device.type == "cpu" and rows.dtype == torch.long and hashgrid_cpu.ready():
        return hashgrid_cpu.increasing(rows)
    return bool((rows[1:] > rows[:-1]).all())


def rows_and_values(grad: Tensor) -> tuple[Tensor, Tensor]:
    """(distinct row ids, summed values) of a sparse gradient with one sparse dimension."""
    if grad.sparse_dim() != 1:
        raise ValueError("LazyAdamW: sparse gradients must have exactly one sparse (row) dimension")
    rows, values = grad._indices()[0], grad._values()
    if grad.is_coalesced():
        return rows, values
    # autograd's gradient accumulator drops the coalesced flag; strictly increasing rows are coalesced anyway
    if rows.numel() < 2 or _increasing(rows):
        return rows, values
    return sum_rows(rows, values)


class LazyAdamW(torch.optim.Optimizer):
    """Decoupled AdamW; sparse gradients update only their rows (see module docstring). Works with LR schedulers."""

    def __init__(
        self,
        params: Iterable[Tensor] | Iterable[dict],
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.99),
        eps: float = 1e-15,
        weight_decay: float = 0.01,
    ):
        if lr < 0 or eps < 0 or weight_decay < 0:
            raise ValueError(f"LazyAdamW: lr, eps and weight_decay must be >= 0 (got {lr}, {eps}, {weight_decay})")
        if not (0.0 <= betas[0] < 1.0 and 0.0 <= betas[1] < 1.0):
            raise ValueError(f"LazyAdamW: betas must be in [0, 1) (got {betas})")
        super().__init__(params, dict(lr=lr, betas=tuple(betas), eps=eps, weight_decay=weight_decay))

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr, (beta1, beta2), eps, wd = group["lr"], group["betas"], group["eps"], group["weight_decay"]
            hyper = (lr, beta1, beta2, eps, wd)
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                sparse = p.grad.is_sparse
                if not state:
                    state["step"] = torch.tensor(0.0)
                    if sparse:  # both moments side by side: one row gather / scatter instead of two
                        state["moments"] = torch.zeros((p.shape[0], 2 * p[0].numel()), dtype=p.dtype, device=p.device)
                    else:
                        state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                        state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["step"] += 1
                step = state["step"].item()
                bc = (lr / (1 - beta1**step), (1 - beta2**step) ** 0.5)
                if sparse:
                    rows, g = rows_and_values(p.grad)
                    self._sparse_update(p, rows, g, state, hyper, bc)
                else:
                    m, v = _moments(p, state)
                    _adamw(p, m, v, p.grad, hyper, bc)
        return loss

    @staticmethod
    def _sparse_update(p: Tensor, rows: Tensor, g: Tensor, state: dict, hyper, bc) -> None:
        """AdamW on the rows of `p` listed in `rows`, in chunks that stay in cache."""
        flat_p = p.view(p.shape[0], -1)
        g = g.reshape(g.shape[0], -1)
        F = flat_p.shape[1]
        if "moments" in state and hashgrid_cpu.adamw_rows(flat_p, state["moments"], rows, g, hyper, bc):
            return  # CPU: one fused pass over the touched rows of parameter and moments
        if "moments" not in state:  # state from a dense-gradient step: keep its layout
            m, v = state["exp_avg"].view_as(flat_p), state["exp_avg_sq"].view_as(flat_p)
        for start in range(0, rows.numel(), _CHUNK):
            r = rows[start : start + _CHUNK]
            gr = g[start : start + _CHUNK]
            pr = flat_p.index_select(0, r)
            if "moments" in state:
                mv = state["moments"].index_select(0, r)
                mr, vr = mv[:, :F].contiguous(), mv[:, F:].contiguous()  # strided maths is slow on CPU
                _adamw(pr, mr, vr, gr, hyper, bc)
                state["moments"].index_copy_(0, r, torch.cat([mr, vr], dim=1, out=mv))
            else:
                mr, vr = m.index_select(0, r), v.index_select(0, r)
                _adamw(pr, mr, vr, gr, hyper, bc)
                m.index_copy_(0, r, mr)
                v.index_copy_(0, r, vr)
            flat_p.index_copy_(0, r, pr)


_CHUNK = 65536  # rows per chunk of a sparse update (~2 MB per tensor at 8 features)


def _moments(p: Tensor, state: dict) -> tuple[Tensor, Tensor]:
    if "moments" in state:  # a parameter that had sparse gradients before
        F = p[0].numel()
        mv = state["moments"]
        return mv[:, :F].view_as(p), mv[:, F:].view_as(p)
    return state["exp_avg"], state["exp_avg_sq"]


def _adamw(p: Tensor, m: Tensor, v: Tensor, g: Tensor, hyper, bc) -> None:
    """One decoupled AdamW update in place, in the op order of torch's single-tensor AdamW."""
    lr, beta1, beta2, eps, wd = hyper
    step_size, bc2_sqrt = bc
    p.mul_(1 - lr * wd)
    m.lerp_(g, 1 - beta1)
    v.mul_(beta2).addcmul_(g, g, value=1 - beta2)
    denom = (v.sqrt() / bc2_sqrt).add_(eps)
    p.addcdiv_(m, denom, value=-step_size)
