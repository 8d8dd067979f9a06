"""One table gradient per grid and step (fields.grad_merge): same gradient as autograd's sum, fewer sparse adds."""

from __future__ import annotations

import pytest
import torch

from neudon_core.fields import hashgrid_cpu
from neudon_core.fields.encoding import HashGrid, HashGridConfig
from neudon_core.fields.grad_merge import fold_grad, merged_table_grads

SMALL = HashGridConfig(n_levels=5, n_features=3, log2_table=11, base_res=4, finest_res=64, init_scale=0.5)
pytestmark = pytest.mark.usefixtures("one_thread")


def _dense(t: torch.Tensor) -> torch.Tensor:
    return t.to_dense() if t.is_sparse else t


def _three_calls(grid: HashGrid, merged: bool) -> torch.Tensor:
    """A render-like call, a no-grad call and two small loss calls (bias, smoothness), one backward."""
    g = torch.Generator().manual_seed(4)
    xs = [torch.rand(n, 3, generator=g) * 2 - 1 for n in (400, 50, 30, 20)]
    grid.table.grad = None
    ctx = merged_table_grads(grid) if merged else torch.enable_grad()
    with ctx:
        loss = grid(xs[0]).square().sum()
        with torch.no_grad():
            grid(xs[1])
        feats, jac = grid.forward_with_jacobian(xs[2])
        loss = loss + feats.sum() + jac.square().sum() + grid(xs[3]).pow(3).sum()
        loss.backward()
    return grid.table.grad


@pytest.mark.parametrize("impl,kernels", [("fast", True), ("fast", False), ("reference", False)])
def test_merged_gradient_equals_autograds_sum(impl, kernels):
    if kernels and not hashgrid_cpu.AVAILABLE:
        pytest.skip("numba CPU kernels unavailable")
    torch.manual_seed(1)
    grid = HashGrid(SMALL, impl)
    grid.use_kernels = kernels
    plain = _dense(_three_calls(grid, merged=False)).clone()
    got = _three_calls(grid, merged=True)
    assert got.is_sparse == (impl == "fast")
    assert torch.allclose(_dense(got), plain, atol=1e-6, rtol=1e-5)
    assert grid.pending is None  # left the context clean


def test_later_calls_read_an_alias_and_the_first_the_table(monkeypatch):
    grid = HashGrid(SMALL, "fast")
    seen = []
    real = HashGrid._table_in
    monkeypatch.setattr(HashGrid, "_table_in", lambda self: seen.append(real(self)) or seen[-1])
    x = torch.rand(10, 3)
    with merged_table_grads(grid):
        (grid(x).sum() + grid(x).sum() + grid(x).sum()).backward()
        with torch.no_grad():
            grid(x)
    assert seen[0] is grid.table
    assert seen[1] is seen[2] and seen[1] is not grid.table and seen[1].data_ptr() == grid.table.data_ptr()
    assert seen[3] is grid.table  # no gradient wanted: the parameter itself


@pytest.mark.skipif(not hashgrid_cpu.AVAILABLE, reason="numba CPU kernels unavailable")
@pytest.mark.parametrize("na,nb", [(0, 5), (5, 0), (300, 40), (40, 300)])
def test_merge_rows_is_a_coalesced_sparse_add(na, nb):
    g = torch.Generator().manual_seed(na + nb)
    n = 500
    ra = torch.randperm(n, generator=g)[:na].sort().values
    rb = torch.randperm(n, generator=g)[:nb].sort().values
    va, vb = torch.randn(na, 3, generator=g), torch.randn(nb, 3, generator=g)
    rows, vals = hashgrid_cpu.merge_rows(ra, va, rb, vb)
    want = (torch.sparse_coo_tensor(ra[None], va, (n, 3)) + torch.sparse_coo_tensor(rb[None], vb, (n, 3))).coalesce()
    assert torch.equal(rows, want.indices()[0])
    assert torch.allclose(vals, want.values())


def test_fold_into_an_empty_or_dense_gradient():
    p = torch.nn.Parameter(torch.zeros(6, 2))
    g = torch.sparse_coo_tensor(torch.tensor([[1, 4]]), torch.ones(2, 2), (6, 2))
    fold_grad(p, g)
    assert p.grad is g
    p.grad = torch.ones(6, 2)
    fold_grad(p, g)
    assert torch.equal(p.grad[1], torch.full((2,), 2.0)) and torch.equal(p.grad[0], torch.ones(2))
