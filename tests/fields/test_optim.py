"""LazyAdamW: dense path equals torch AdamW, sparse path updates only touched rows, exact resume, small fit."""

from __future__ import annotations


import pytest
import torch

from neudon_core.fields.encoding import HashGrid, HashGridConfig, parameter_groups
from neudon_core.fields import hashgrid_cpu
from neudon_core.optim import LazyAdamW


pytestmark = pytest.mark.usefixtures("one_thread")


def sparse_grad(rows: list[int], values: torch.Tensor, n: int) -> torch.Tensor:
    return torch.sparse_coo_tensor(torch.tensor([rows]), values, (n, values.shape[1]), check_invariants=True)


def test_dense_path_is_torch_adamw_with_a_scheduler():
    torch.manual_seed(0)
    p1 = torch.nn.Parameter(torch.randn(40, 5))
    p2 = torch.nn.Parameter(p1.detach().clone())
    o1 = LazyAdamW([p1], lr=1e-2, weight_decay=0.05)
    o2 = torch.optim.AdamW([p2], lr=1e-2, betas=(0.9, 0.99), eps=1e-15, weight_decay=0.05)
    s1 = torch.optim.lr_scheduler.ExponentialLR(o1, 0.9)
    s2 = torch.optim.lr_scheduler.ExponentialLR(o2, 0.9)
    for _ in range(15):
        g = torch.randn(40, 5)
        p1.grad, p2.grad = g.clone(), g.clone()
        o1.step(), o2.step(), s1.step(), s2.step()
    assert torch.equal(p1, p2)
    assert o1.param_groups[0]["lr"] == pytest.approx(1e-2 * 0.9**15)


def test_sparse_rows_follow_adamw_and_untouched_rows_stay_put():
    torch.manual_seed(0)
    n = 30
    lazy = torch.nn.Parameter(torch.randn(n, 4))
    dense = torch.nn.Parameter(lazy.detach().clone())
    o_lazy = LazyAdamW([lazy], lr=1e-2)
    o_dense = LazyAdamW([dense], lr=1e-2)
    touched = [1, 4, 5, 17, 29]
    untouched = [i for i in range(n) if i not in touched]
    start = lazy.detach().clone()
    for _ in range(6):
        v = torch.randn(len(touched), 4)
        lazy.grad = sparse_grad(touched, v, n)
        g = torch.zeros(n, 4)
        g[touched] = v
        dense.grad = g
        o_lazy.step(), o_dense.step()
    assert torch.allclose(lazy[touched], dense[touched], rtol=1e-6, atol=1e-7)  # float32 rounding (fused CPU path)
    assert torch.equal(lazy[untouched].detach(), start[untouched])  # no weight decay on untouched rows
    assert not torch.equal(dense[untouched].detach(), start[untouched])  # dense AdamW decays them
    assert o_lazy.state[lazy]["moments"][untouched].abs().max() == 0  # moments of untouched rows: not decayed, still 0


def test_uncoalesced_sparse_gradient_is_summed():
    n = 10
    a = torch.nn.Parameter(torch.zeros(n, 2))
    b = torch.nn.Parameter(torch.zeros(n, 2))
    oa, ob = LazyAdamW([a], lr=0.1), LazyAdamW([b], lr=0.1)
    a.grad = sparse_grad([3, 1, 3], torch.tensor([[1.0, 2.0], [0.5, 0.5], [1.0, -4.0]]), n)
    b.grad = sparse_grad([1, 3], torch.tensor([[0.5, 0.5], [2.0, -2.0]]), n).coalesce()
    oa.step(), ob.step()
    assert torch.equal(a, b)


def _fit_model(impl: str, seed: int = 0):
    torch.manual_seed(seed)
    cfg = HashGridConfig(n_levels=6, n_features=2, log2_table=12, base_res=4, finest_res=48)
    grid = HashGrid(cfg, impl)
    net = torch.nn.Sequential(torch.nn.Linear(grid.out_dim + 3, 32), torch.nn.Softplus(beta=100), torch.nn.Linear(32, 1))
    return torch.nn.ModuleDict(dict(grid=grid, net=net))


def _sdf(model, x):
    return model["net"](torch.cat([x, model["grid"](x)], dim=1))[:, 0]


def test_state_dict_round_trip_resumes_identically(tmp_path):
    def steps(model, opt, k, gen):
        for _ in range(k):
            x = torch.rand(256, 3, generator=gen) * 2 - 1
            loss = (_sdf(model, x) - (x.norm(dim=1) - 0.5)).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

    model = _fit_model("fast")
    sparse, dense = parameter_groups(model)
    opt = LazyAdamW([dict(params=sparse), dict(params=dense)], lr=1e-2)
    gen = torch.Generator().manual_seed(5)
    steps(model, opt, 5, gen)
    path = tmp_path / "ckpt.pt"
    torch.save(dict(model=model.state_dict(), opt=opt.state_dict(), gen=gen.get_state()), path)
    steps(model, opt, 5, gen)

    ck = torch.load(path, weights_only=True)
    model2 = _fit_model("fast", seed=123)
    model2.load_state_dict(ck["model"])
    s2, d2 = parameter_groups(model2)
    opt2 = LazyAdamW([dict(params=s2), dict(params=d2)], lr=1e-2)
    opt2.load_state_dict(ck["opt"])
    gen2 = torch.Generator()
    gen2.set_state(ck["gen"])
    steps(model2, opt2, 5, gen2)
    for (k, a), (_, b) in zip(model.state_dict().items(), model2.state_dict().items()):
        assert torch.equal(a, b), k


def _fit(impl: str, steps: int = 200, data_seed: int = 7) -> torch.Tensor:
    """L1 fit of a torus SDF; returns the losses averaged over 20-step windows (single steps are noisy)."""
    model = _fit_model(impl)
    sparse, dense = parameter_groups(model)
    lr = 3e-3
    if impl == "fast":
        assert sparse
        opt = LazyAdamW([dict(params=sparse), dict(params=dense)], lr=lr)
    else:
        assert not sparse
        opt = torch.optim.AdamW(dense, lr=lr, betas=(0.9, 0.99), eps=1e-15, weight_decay=0.01)
    gen = torch.Generator().manual_seed(data_seed)
    losses = []
    for _ in range(steps):
        x = torch.rand(1024, 3, generator=gen) * 2 - 1
        target = torch.sqrt((x[:, :2].norm(dim=1) - 0.5) ** 2 + x[:, 2] ** 2) - 0.2
        loss = (_sdf(model, x) - target).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return torch.tensor(losses).view(steps // 20, 20).mean(1)


def test_lazy_fit_follows_the_dense_reference_curve():
    """Acceptance 3: same seed, 200 steps; lazy row updates must not change the loss curve materially.

    "Noise" is measured, not assumed: the dense reference run again with another batch order.
    """
    fast, ref, ref_other = _fit("fast"), _fit("reference"), _fit("reference", data_seed=8)
    assert fast[-1] < 0.05 * fast[0] and ref[-1] < 0.05 * ref[0]  # both really learn
    dev = (fast / ref).log().abs()
    noise = (ref_other / ref).log().abs()
    assert dev.max() < 0.12, fast / ref
    assert dev.max() <= 2 * noise.max() + 0.03, (fast / ref, ref_other / ref)


def test_dense_then_sparse_gradients_on_one_parameter():
    torch.manual_seed(0)
    p = torch.nn.Parameter(torch.randn(12, 3))
    q = torch.nn.Parameter(p.detach().clone())
    op, oq = LazyAdamW([p], lr=0.05), LazyAdamW([q], lr=0.05)
    g1 = torch.randn(12, 3)
    p.grad, q.grad = g1.clone(), g1.clone()
    op.step(), oq.step()
    v = torch.randn(12, 3)
    p.grad = sparse_grad(list(range(12)), v, 12)  # every row touched: must equal the dense update
    q.grad = v.clone()
    op.step(), oq.step()
    assert torch.allclose(p, q, atol=1e-7)


@pytest.mark.skipif(not hashgrid_cpu.AVAILABLE, reason="numba CPU kernels unavailable")
def test_fused_cpu_row_update_equals_the_torch_row_update(monkeypatch):
    torch.manual_seed(0)
    n = 50
    a = torch.nn.Parameter(torch.randn(n, 8))
    b = torch.nn.Parameter(a.detach().clone())
    oa, ob = LazyAdamW([a], lr=1e-2, weight_decay=0.05), LazyAdamW([b], lr=1e-2, weight_decay=0.05)
    for it in range(8):
        rows = sorted(torch.randperm(n)[:20].tolist())
        v = torch.randn(len(rows), 8)
        a.grad, b.grad = sparse_grad(rows, v, n).coalesce(), sparse_grad(rows, v, n).coalesce()
        oa.step()  # fused kernel
        monkeypatch.setattr(hashgrid_cpu, "AVAILABLE", False)
        ob.step()  # torch index_select / index_copy path
        monkeypatch.setattr(hashgrid_cpu, "AVAILABLE", True)
    assert torch.allclose(a, b, rtol=0, atol=1e-6)
    assert torch.allclose(oa.state[a]["moments"], ob.state[b]["moments"], rtol=1e-5, atol=1e-9)
