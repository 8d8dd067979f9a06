"""The chunked per-draw colour tail gives the plain layers' values and gradients."""

import pytest
import torch

import neudon_core.fields.draw_tail as DT
from neudon_core.fields.color import ColorNet


@pytest.mark.parametrize("rows", [7, 4096, 0])  # many chunks with a ragged last one, one chunk, the plain path
def test_draw_colours_match_full_forwards_in_value_and_gradient(monkeypatch, rows):
    import neudon_core.fields.color as C

    if rows:
        monkeypatch.setattr(DT, "ROWS_PER_CHUNK", rows)
    else:  # what a GPU runs
        monkeypatch.setattr(C, "CHUNKED_DEVICES", ())
    torch.manual_seed(1)
    net = ColorNet(6, 3, hidden=16, layers=3, appearance_dim=4, dir_freq=2).double()
    P, N = 11, 5
    x = torch.randn(P, 3, dtype=torch.float64, requires_grad=True)
    z = torch.randn(P, 6, dtype=torch.float64, requires_grad=True)
    d = torch.nn.functional.normalize(torch.randn(P, 3, dtype=torch.float64), dim=-1)
    n0 = torch.nn.functional.normalize(torch.randn(P, 3, dtype=torch.float64), dim=-1).requires_grad_()
    nd = torch.nn.functional.normalize(n0.detach()[:, None] + 0.3 * torch.randn(P, N, 3, dtype=torch.float64), dim=-1)
    nd.requires_grad_()
    ids = torch.randint(0, 3, (P,))
    g = torch.randn(P, N, 3, dtype=torch.float64)
    leaves = [x, z, n0, nd, *net.parameters()]

    got = net.forward_draws(x, z, n0, nd, d, ids)
    g_got = torch.autograd.grad(got, leaves, g, allow_unused=True)
    want = torch.stack([net(x, z, nd[:, j], d, ids) for j in range(N)], 1)
    g_want = torch.autograd.grad(want, leaves, g, allow_unused=True)

    torch.testing.assert_close(got, want, atol=1e-12, rtol=1e-10)
    for a, b in zip(g_got, g_want):
        if b is None:  # the full forwards never read n0; the draws' form reads it twice, with opposite signs
            assert a is None or float(a.abs().max()) < 1e-10
        else:
            torch.testing.assert_close(a, b, atol=1e-11, rtol=1e-9)
