"""Hash grid: layout, interpolation, and the fast (sparse-gradient) path against the dense reference."""

from __future__ import annotations

import math

import pytest
import torch

from neudon_core.errors import ConfigError
from neudon_core.fields import hashgrid_cpu
from neudon_core.fields.encoding import PRIMES, HashGrid, HashGridConfig, parameter_groups

SMALL = HashGridConfig(n_levels=5, n_features=3, log2_table=11, base_res=4, finest_res=64, init_scale=0.5)


pytestmark = pytest.mark.usefixtures("one_thread")


def pair(cfg: HashGridConfig = SMALL, dtype=torch.float32):
    torch.manual_seed(1)
    fast = HashGrid(cfg, "fast").to(dtype)
    ref = HashGrid(cfg, "reference").to(dtype)
    ref.load_state_dict(fast.state_dict())
    return fast, ref


def random_points(n: int, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(2)
    return (torch.rand(n, 3, generator=g, dtype=dtype) * 2.2 - 1.1)  # some outside the box (clamped)


def ray_points(n_rays: int, n_samples: int, dtype=torch.float32) -> torch.Tensor:
    """Spatially coherent samples: points along rays, as the renderer produces them."""
    g = torch.Generator().manual_seed(3)
    o = torch.randn(n_rays, 3, generator=g, dtype=dtype)
    o = 1.5 * o / o.norm(dim=1, keepdim=True)
    d = -o + 0.3 * torch.randn(n_rays, 3, generator=g, dtype=dtype)
    d = d / d.norm(dim=1, keepdim=True)
    t = torch.linspace(0.2, 2.8, n_samples, dtype=dtype)
    return (o[:, None] + t[None, :, None] * d[:, None]).reshape(-1, 3)


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    a = a.to_dense() if a.is_sparse else a
    b = b.to_dense() if b.is_sparse else b
    return ((a - b).norm() / b.norm().clamp_min(1e-30)).item()


def test_paper_layout():
    cfg = HashGridConfig.paper()
    g = HashGrid(cfg, "reference")
    res = g.resolutions
    assert res[0] == 32 and res[-1] == 2048 and len(res) == 16
    assert all(b > a for a, b in zip(res, res[1:]))
    for r, size, hashed in zip(res, g.sizes, g.hashed):
        assert hashed == ((r + 1) ** 3 > 2**19)
        assert size == (2**19 if hashed else (r + 1) ** 3)
    assert g.out_dim == 128
    assert g.table.abs().max().item() <= 1e-4


def test_bad_config_is_a_config_error():
    with pytest.raises(ConfigError):
        HashGrid(HashGridConfig(finest_res=8, base_res=16))
    with pytest.raises(ConfigError):
        HashGrid(SMALL, impl="cuda-magic")


def test_interpolation_reproduces_linear_function_on_dense_level():
    """A dense level whose table holds a linear function of the vertex position interpolates it exactly."""
    cfg = HashGridConfig(n_levels=1, n_features=1, log2_table=12, base_res=8, finest_res=8)
    g = HashGrid(cfg, "reference").double()
    r = 8
    ijk = torch.stack(torch.meshgrid(*[torch.arange(r + 1)] * 3, indexing="ij"), -1).reshape(-1, 3)
    flat = ijk[:, 0] + ijk[:, 1] * (r + 1) + ijk[:, 2] * (r + 1) ** 2
    xyz = ijk.double() / r * 2 - 1
    a = torch.tensor([0.3, -1.2, 0.7], dtype=torch.float64)
    with torch.no_grad():
        g.table[flat, 0] = xyz @ a + 0.25
    x = random_points(200, torch.float64).clamp(-1, 1)
    assert torch.allclose(g(x)[:, 0], x @ a + 0.25, atol=1e-12)
    _, jac = g.forward_with_jacobian(x)
    assert torch.allclose(jac[:, 0, :], a.expand(200, 3), atol=1e-10)


def test_hashed_level_uses_the_prime_hash():
    cfg = HashGridConfig(n_levels=1, n_features=1, log2_table=8, base_res=16, finest_res=16)
    g = HashGrid(cfg, "reference").double()
    assert g.hashed == [True]
    i, j, k = 5, 11, 3
    row = ((i * PRIMES[0]) ^ (j * PRIMES[1]) ^ (k * PRIMES[2])) % 2**8
    with torch.no_grad():
        g.table.zero_()
        g.table[row, 0] = 1.0
    x = torch.tensor([[i, j, k]], dtype=torch.float64) / 16 * 2 - 1  # exactly on the vertex
    assert g(x)[0, 0].item() == pytest.approx(1.0)


@pytest.mark.parametrize("points", ["random", "rays"])
def test_fast_matches_reference_first_and_second_order(points):
    fast, ref = pair()
    x0 = random_points(3000) if points == "random" else ray_points(64, 48)
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(4))
    results = {}
    for name, m in (("fast", fast), ("ref", ref)):
        x = x0.clone().requires_grad_()
        y = m(x)
        (gx,) = torch.autograd.grad((y @ w).sin().sum(), x, create_graph=True)
        loss = (y @ w).square().mean() + (gx.norm(dim=1) - 1).square().mean()
        gt, gxx = torch.autograd.grad(loss, [m.table, x])
        results[name] = dict(y=y.detach(), gx=gx.detach(), gt=gt, gxx=gxx)
    assert results["fast"]["gt"].is_sparse and not results["ref"]["gt"].is_sparse
    for key in ("y", "gx", "gt", "gxx"):
        assert rel(results["fast"][key], results["ref"][key]) < 1e-5, key
    assert results["ref"]["gxx"].abs().sum() > 0  # the second-order term is really there


def test_sparse_gradient_holds_only_touched_rows():
    fast, ref = pair()
    x = ray_points(8, 16)
    fast(x).sum().backward()
    g = fast.table.grad
    assert g.is_sparse
    rows = g._indices()[0]
    assert bool((rows[1:] > rows[:-1]).all())  # distinct and sorted: already coalesced
    n_rows = rows.numel()
    assert 0 < n_rows <= x.shape[0] * SMALL.n_levels * 8
    assert n_rows < fast.table.shape[0] / 2
    ref(x).sum().backward()
    touched = ref.table.grad.abs().sum(1) > 0
    assert set(g._indices()[0].tolist()) >= set(touched.nonzero()[:, 0].tolist())


def test_jacobian_matches_autograd_and_trains_the_table():
    fast, ref = pair(dtype=torch.float64)
    x = random_points(500, torch.float64).clamp(-0.99, 0.99)
    feats_f, jac_f = fast.forward_with_jacobian(x)
    feats_r, jac_r = ref.forward_with_jacobian(x)
    assert rel(feats_f, ref(x)) < 1e-12 and rel(jac_f, jac_r) < 1e-12
    # the analytic Jacobian equals autograd's: jvp along each axis (points are independent)
    for k in range(3):
        e = torch.zeros_like(x)
        e[:, k] = 1
        _, col = torch.func.jvp(ref, (x,), (e,))
        assert rel(jac_r[:, :, k], col) < 1e-10
    # a loss on the Jacobian trains the table, with the same gradient as the double-backward route
    w = torch.randn(fast.out_dim, dtype=torch.float64)
    (jac_f.transpose(1, 2) @ w).square().sum().backward()
    xr = x.clone().requires_grad_()
    (gx,) = torch.autograd.grad(ref(xr) @ w, xr, torch.ones(500, dtype=torch.float64), create_graph=True)
    gx.square().sum().backward()
    assert rel(fast.table.grad, ref.table.grad) < 1e-10


def test_level_mask_zeroes_fine_levels_and_their_gradients():
    fast, ref = pair()
    x = random_points(400)
    for m in (fast, ref):
        m.level_mask(2)
    y = fast(x)
    F = SMALL.n_features
    assert y[:, 2 * F :].abs().max() == 0 and y[:, : 2 * F].abs().max() > 0
    assert rel(y, ref(x)) < 1e-6
    y.square().sum().backward()
    rows = fast.table.grad._indices()[0]
    assert rows.max().item() < fast.sizes[0] + fast.sizes[1]
    _, jac = fast.forward_with_jacobian(x)
    assert jac[:, 2 * F :].abs().max() == 0
    fast.level_mask(0)
    assert fast(x).abs().max() == 0


def test_parameter_groups_split_table_from_networks():
    grid = HashGrid(SMALL, "fast")
    net = torch.nn.Sequential(torch.nn.Linear(grid.out_dim, 8), torch.nn.Linear(8, 1))
    model = torch.nn.ModuleDict(dict(grid=grid, net=net, ref=HashGrid(SMALL, "reference")))
    sparse, dense = parameter_groups(model)
    assert [id(p) for p in sparse] == [id(grid.table)]
    assert len(dense) == 5 and all(p is not grid.table for p in dense)


def test_gradient_accumulates_over_several_calls():
    fast, ref = pair()
    xa, xb = random_points(300), ray_points(4, 32)
    for m in (fast, ref):
        m(xa).sum().backward()
        m.forward_with_jacobian(xb)[1].square().sum().backward()
    assert rel(fast.table.grad.coalesce(), ref.table.grad) < 1e-6


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    fast, ref = pair()
    x = random_points(2000)
    y_cpu = fast(x)
    fast_cuda = fast.cuda()
    y = fast_cuda(x.cuda())
    assert rel(y.cpu(), y_cpu.detach()) < 1e-5
    y.square().sum().backward()
    assert fast_cuda.table.grad.is_sparse


def test_out_of_box_points_are_clamped():
    fast, _ = pair()
    x = torch.tensor([[3.0, -5.0, 0.2]], requires_grad=True)
    y = fast(x)
    y_in = fast(torch.tensor([[1.0, -1.0, 0.2]]))
    assert torch.allclose(y, y_in)
    (g,) = torch.autograd.grad(y.sum(), x)
    assert g[0, 0] == 0 and g[0, 1] == 0 and math.isfinite(g[0, 2].item())


def test_bench_case_runs_and_reports_phases():
    from neudon_core.bench.encoding import run_case

    r = run_case("cpu", "fast", 480, repeats=1, warmup=0, device_name="cpu")
    assert r.points == 480 and r.forward_s > 0 and r.backward_s > 0 and r.step_s > 0
    assert r.total_s == pytest.approx(r.forward_s + r.backward_s + r.step_s)


@pytest.mark.skipif(not hashgrid_cpu.AVAILABLE, reason="numba CPU kernels unavailable")
def test_bench_floor_touches_the_rows_the_grid_uses():
    """The floor case moves the rows the kernels compute, and those are the torch path's rows, or its 'max
    speed-up' means nothing."""
    from neudon_core.bench.encoding import ray_points, run_case

    grid = HashGrid(SMALL, "fast")
    x = ray_points(480, torch.device("cpu"))
    with torch.no_grad():
        _, _, rows, w = hashgrid_cpu.encode(grid._kernel_meta(), x, grid.table, grid.n_active, grid.out_dim, keep=True)
    idx, w_torch = grid._fast_weights(x, with_dw=False)
    assert torch.equal(rows.long(), idx)
    assert rel(w, w_torch[..., 0]) < 1e-7
    r = run_case("cpu", "floor", 480, repeats=1, warmup=0, device_name="cpu")
    assert r.impl == "floor" and r.forward_s > 0 and r.backward_s > 0 and r.step_s > 0


def test_bench_cli_rejects_unknown_size_with_exit_2(monkeypatch, capsys):
    import sys

    from neudon_cli import app as cli

    monkeypatch.setattr(sys, "argv", ["neudon", "bench", "encoding", "--sizes", "huge"])
    with pytest.raises(SystemExit) as e:
        cli.main()
    assert e.value.code == 2
    assert "unknown size" in capsys.readouterr().err


needs_kernels = pytest.mark.skipif(not hashgrid_cpu.AVAILABLE, reason="numba CPU kernels unavailable")


@needs_kernels
@pytest.mark.parametrize("points", ["random", "rays"])
@pytest.mark.parametrize("active", [SMALL.n_levels, 3])
@pytest.mark.parametrize("backward", ["dense", "bitset"])
def test_cpu_kernels_match_the_torch_path_and_the_reference(points, active, backward, monkeypatch):
    # dense: every table summed densely; bitset: no dense copy allowed at all (the many-corner rule would
    # otherwise take the dense path for this small table too)
    monkeypatch.setattr(hashgrid_cpu, "_DENSE_MAX" if backward == "dense" else "_DENSE_BYTES", 1 << 40 if backward == "dense" else 0)
    fast, ref = pair()
    for m in (fast, ref):
        m.level_mask(active)
    x = random_points(3000) if points == "random" else ray_points(64, 48)
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(4))
    out = {}
    for name, m, kernels in (("kernel", fast, True), ("torch", fast, False), ("ref", ref, False)):
        m.use_kernels = kernels
        m.table.grad = None
        y = m(x)
        (y @ w).sin().sum().backward()
        out[name] = (y.detach(), m.table.grad)
    rows = out["kernel"][1]._indices()[0]
    assert bool((rows[1:] > rows[:-1]).all())  # distinct and ascending: a coalesced gradient
    for name in ("torch", "ref"):
        assert rel(out["kernel"][0], out[name][0]) < 1e-6, name
        assert rel(out["kernel"][1], out[name][1]) < 1e-5, name
    # the touched-row marks are cleared behind themselves: a second identical backward gives the same gradient
    fast.use_kernels, fast.table.grad = True, None
    (fast(x) @ w).sin().sum().backward()
    assert rel(fast.table.grad, out["kernel"][1]) < 1e-7


@needs_kernels
def test_kernels_run_only_where_no_input_gradient_is_needed(monkeypatch):
    fast, _ = pair()
    calls = []
    real = hashgrid_cpu.KernelEncode.apply
    monkeypatch.setattr(hashgrid_cpu.KernelEncode, "apply", lambda *a: calls.append(1) or real(*a))
    x = random_points(50)
    fast(x)
    assert len(calls) == 1
    fast(x.clone().requires_grad_())  # d/dx wanted: the differentiable torch path
    fast.forward_with_jacobian(x)
    with torch.no_grad():
        fast(x.clone().requires_grad_())  # no graph at all: kernels again
    assert len(calls) == 2


@needs_kernels
def test_cpu_jacobian_kernel_matches_the_torch_path():
    fast, ref = pair()
    x = torch.cat([ray_points(32, 48), random_points(500)])  # includes clamped points outside the box
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(5))
    out = {}
    for name, m, kernels in (("kernel", fast, True), ("torch", fast, False), ("ref", ref, False)):
        m.use_kernels = kernels
        m.table.grad = None
        y, jac = m.forward_with_jacobian(x)
        loss = (y @ w).sin().sum() + ((jac * w[None, :, None]).sum(1).norm(dim=1) - 1).square().sum()
        loss.backward()
        out[name] = (y.detach(), jac.detach(), m.table.grad)
    for name in ("torch", "ref"):
        for k in range(3):
            assert rel(out["kernel"][k], out[name][k]) < 1e-5, (name, k)


@needs_kernels
def test_pooled_buffers_never_overwrite_a_gradient_or_output_still_held():
    """Per-step arrays are reused, but a gradient the caller keeps (accumulation, logging) must stay intact."""
    fast, ref = pair()
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(6))
    xa, xb = random_points(2000), ray_points(40, 48)
    ya = fast(xa)
    (ya @ w).sin().sum().backward()
    kept, kept_copy, ya_copy = fast.table.grad, fast.table.grad.clone(), ya.detach().clone()
    fast.table.grad = None
    for _ in range(3):  # more steps than the pool needs to recycle everything that is free
        fast.table.grad = None
        (fast(xb) @ w).sin().sum().backward()
    assert torch.equal(kept._values(), kept_copy._values()) and torch.equal(kept._indices(), kept_copy._indices())
    assert torch.equal(ya.detach(), ya_copy)
    # accumulation over two backward passes without zeroing equals the reference's
    for m in (fast, ref):
        m.table.grad = None
        for x in (xa, xb):
            (m(x) @ w).sin().sum().backward()
    assert rel(fast.table.grad, ref.table.grad) < 1e-5


@needs_kernels
def test_kernel_outputs_take_in_place_ops_and_no_grad_chunks_match(monkeypatch):
    fast, _ = pair()
    x = random_points(1000)
    y = fast(x)
    y.mul_(2.0)  # an output built from a pooled buffer is not a no-grad view: in-place works
    monkeypatch.setattr(hashgrid_cpu, "_NO_GRAD_CHUNK", 96)  # many chunks, a ragged last one
    with torch.no_grad():
        chunked = fast(x)
        chunked_y, chunked_j = fast.forward_with_jacobian(x)
    y_keep, j_keep = fast.forward_with_jacobian(x)
    assert torch.equal(chunked * 2.0, y.detach())
    assert torch.equal(chunked_y, y_keep.detach()) and torch.equal(chunked_j, j_keep.detach())


@needs_kernels
def test_a_failed_backward_leaves_no_touched_row_marks(monkeypatch):
    monkeypatch.setattr(hashgrid_cpu, "_DENSE_BYTES", 0)  # the bitset path (the dense one keeps no marks)
    fast, ref = pair()
    x = random_points(500)
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(7))

    def boom(*args):
        raise KeyboardInterrupt

    real = hashgrid_cpu._scatter
    monkeypatch.setattr(hashgrid_cpu, "_scatter", boom)
    with pytest.raises(KeyboardInterrupt):
        (fast(x) @ w).sin().sum().backward()
    assert not fast._kernel_meta().bits[:, 0].any()
    monkeypatch.setattr(hashgrid_cpu, "_scatter", real)
    fast.table.grad = None
    for m in (fast, ref):
        (m(x) @ w).sin().sum().backward()
    assert rel(fast.table.grad, ref.table.grad) < 1e-5


@needs_kernels
def test_dense_and_bitset_backwards_give_the_same_rows_and_sums_at_any_thread_count(monkeypatch):
    import numba

    fast, _ = pair()
    x = torch.cat([ray_points(40, 48), random_points(700)])
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(5))
    grads = {}
    n0, many = numba.get_num_threads(), numba.config.NUMBA_NUM_THREADS
    try:
        for name, key, value, threads in (("bitset", "_DENSE_BYTES", 0, many), ("dense", "_DENSE_MAX", 1 << 40, many),
                                          ("dense 1 thread", "_DENSE_MAX", 1 << 40, 1)):
            monkeypatch.setattr(hashgrid_cpu, key, value)
            numba.set_num_threads(threads)
            fast.table.grad = None
            (fast(x) @ w).sin().sum().backward()
            grads[name] = fast.table.grad.coalesce()
    finally:
        numba.set_num_threads(n0)
    for name in ("dense", "dense 1 thread"):
        assert torch.equal(grads[name]._indices(), grads["bitset"]._indices()), name
        assert rel(grads[name], grads["bitset"]) < 1e-6, name


@needs_kernels
def test_increasing_check_matches_torch():
    for rows in ([], [3], [1, 2, 5], [1, 1, 2], [4, 2], list(range(0, 10**5, 3)) + [7]):
        t = torch.tensor(rows, dtype=torch.long)
        assert hashgrid_cpu.increasing(t) == bool(t.numel() < 2 or (t[1:] > t[:-1]).all()), rows


@needs_kernels
def test_kernels_take_an_empty_batch():
    fast, _ = pair()
    x = torch.zeros(0, 3)
    y, jac = fast.forward_with_jacobian(x)
    (fast(x).sum() + y.sum() + jac.sum()).backward()
    assert y.shape == (0, fast.out_dim) and jac.shape == (0, fast.out_dim, 3) and fast.table.grad._nnz() == 0


@pytest.mark.parametrize("jacobian", [False, True])
def test_portable_ops_match_the_csr_products(jacobian, monkeypatch):
    """Off the CPU the fast path sums with gathers and index_add_ (cuSPARSE documents CSR as sorted and
    duplicate-free; ours repeats a row where a cell's corners hash together): same features, same gradients."""
    from neudon_core.fields import hashgrid_sparse

    fast, ref = pair()
    fast.use_kernels = False
    x = ray_points(64, 48).requires_grad_()
    w = torch.randn(fast.out_dim, generator=torch.Generator().manual_seed(4))
    out = {}
    for portable in (False, True):
        monkeypatch.setattr(hashgrid_sparse, "PORTABLE", portable)
        fast.table.grad, x.grad = None, None
        if jacobian:
            y, jac = fast.forward_with_jacobian(x)
            loss = (y @ w).sin().sum() + jac.square().sum()
        else:
            y = fast(x)
            loss = (y @ w).sin().sum()
        loss.backward()
        g = fast.table.grad
        assert g.is_sparse and bool((g._indices()[0][1:] > g._indices()[0][:-1]).all())  # coalesced rows
        out[portable] = (y.detach(), g, None if x.grad is None else x.grad.clone())
    assert rel(out[True][0], out[False][0]) < 1e-6
    assert rel(out[True][1], out[False][1]) < 1e-5
    if out[False][2] is not None:
        assert rel(out[True][2], out[False][2]) < 1e-5
    # and both against the reference implementation (plain dense gathers, no sparse gradient)
    ref.table.grad = None
    y = ref.forward_with_jacobian(x)[0] if jacobian else ref(x)
    assert rel(out[True][0], y.detach()) < 1e-6


def test_portable_sum_rows_is_a_coalesce(monkeypatch):
    from neudon_core.fields import hashgrid_sparse

    idx = torch.tensor([5, 2, 5, 9, 2, 2])
    vals = torch.arange(12.0).reshape(6, 2)
    got = {}
    for portable in (False, True):
        monkeypatch.setattr(hashgrid_sparse, "PORTABLE", portable)
        got[portable] = hashgrid_sparse.sum_rows(idx, vals)
    want = torch.sparse_coo_tensor(idx[None], vals, (10, 2)).coalesce()
    for rows, summed in got.values():
        assert torch.equal(rows, want.indices()[0]) and torch.allclose(summed, want.values())
