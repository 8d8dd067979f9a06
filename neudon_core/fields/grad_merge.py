"""One sparse table gradient per hash grid and step, however many grid calls the step makes.

Why: each grid call with a table gradient gives the table a sparse gradient of its own, and autograd sums
them with torch's sparse add, ~15-20 ms a step at the cpu profile's table (the render's gradient touches
most rows; the bias and smoothness terms call the grid again), about 8 % of a stage-2 step. Inside
`merged_table_grads`, a grid's first call with gradient reads its table and every later one reads an
alias of it (a detached leaf sharing its storage); on leaving, the alias's gradient is folded into the
table's with one linear merge of the two row lists (`hashgrid_cpu.merge_rows`).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator

import torch
from torch import Tensor, nn

from neudon_core.fields import hashgrid_cpu
from neudon_core.fields.encoding import HashGrid
from neudon_core.fields.hashgrid_sparse import sparse_rows


@dataclass
class PendingGrad:
    """A grid's state inside `merged_table_grads`: whether its table was read, and the alias later calls read."""

    used: bool = False
    alias: Tensor | None = None

    def table_for_call(self, table: Tensor) -> Tensor:
        if not self.used:
            self.used = True
            return table
        if self.alias is None:
            self.alias = table.detach().requires_grad_(True)
        return self.alias


@contextmanager
def merged_table_grads(module: nn.Module) -> Iterator[None]:
    """Forward and backward of one step inside: each hash grid of `module` ends with one table gradient."""
    grids = [m for m in module.modules() if isinstance(m, HashGrid)]
    for g in grids:
        g.pending = PendingGrad()
    try:
        yield
    finally:
        for g in grids:
            p, g.pending = g.pending, None
            if p is not None and p.alias is not None and p.alias.grad is not None:
                fold_grad(g.table, p.alias.grad, g)


def fold_grad(param: Tensor, g: Tensor, grid: HashGrid | None = None) -> None:
    """param.grad += g; two sparse CPU gradients by one merge of their ascending rows (into `grid`'s pooled
    buffers where given)."""
    from neudon_core.optim import rows_and_values

    a = param.grad
    if a is None:
        param.grad = g
    elif a.is_sparse and g.is_sparse and a.device.type == "cpu" and a.dtype == torch.float32 and hashgrid_cpu.ready():
        pool = None if grid is None else grid._kernel_meta().pool
        rows, vals = hashgrid_cpu.merge_rows(*rows_and_values(a), *rows_and_values(g), pool)
        param.grad = sparse_rows(rows, vals, param.shape[0])
    else:
        param.grad = a + g
