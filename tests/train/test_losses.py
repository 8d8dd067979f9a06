"""Losses against their formulas: adaptive weights, beta-NLL, eikonal, smoothness, bias correction."""

from __future__ import annotations

import pytest
import torch

from neudon_core.train import losses as L


def test_adaptive_weights_range_and_monotone():
    var = torch.logspace(-6, -1, 200)[torch.randperm(200)]
    w = L.adaptive_weights(var, mu=0.8, eta=1.0, k=10.0, tau=0.5)
    assert torch.all(w >= 0.8) and torch.all(w <= 1.8)
    order = torch.argsort(var)
    assert torch.all(w[order][1:] >= w[order][:-1])
    # min-max normalised over the batch: the extremes sit at the sigmoid's ends
    lo, hi = w[order][0], w[order][-1]
    assert torch.allclose(lo, torch.tensor(0.8 + 1.0 / (1 + torch.exp(torch.tensor(5.0)))), atol=1e-4)
    assert torch.allclose(hi, torch.tensor(0.8 + 1.0 / (1 + torch.exp(torch.tensor(-5.0)))), atol=1e-4)
    # detached: no gradient to the uncertainty through the weights
    v = var.clone().requires_grad_(True)
    assert not L.adaptive_weights(v, 0.8, 1.0, 10.0, 0.5).requires_grad


def test_beta_nll_formula_and_stop_gradient():
    pred = torch.tensor([[0.2, 0.4, 0.6]])
    gt = torch.tensor([[0.3, 0.4, 0.5]])
    var = torch.tensor([0.01], requires_grad=True)
    loss = L.beta_nll(pred, gt, var, gamma=0.5, eps=1e-3)
    beta = 0.1
    err = (0.1 + 0.0 + 0.1) / 3
    want = beta**0.5 * (err / (beta + 1e-3) + torch.log(torch.tensor(beta + 1e-3)))
    assert torch.allclose(loss, want, atol=1e-5)
    loss.backward()
    # d/dbeta of the NLL term only (the weighting factor is a stop-gradient)
    dnll_dbeta = beta**0.5 * (-err / (beta + 1e-3) ** 2 + 1 / (beta + 1e-3))
    assert torch.allclose(var.grad, torch.tensor([dnll_dbeta / (2 * beta)]), rtol=1e-3)


def test_eikonal_smoothness_bias():
    g = torch.nn.functional.normalize(torch.randn(10, 3), dim=-1)
    assert float(L.eikonal(g)) < 1e-10
    assert abs(float(L.eikonal(2 * g)) - 1.0) < 1e-5
    assert float(L.smoothness(g, g)) < 1e-10
    assert abs(float(L.smoothness(g, -g)) - 4.0) < 1e-4
    w = torch.full((10,), 2.0)
    assert abs(float(L.eikonal(2 * g, w)) - 2.0) < 1e-5
    assert abs(float(L.bias_correction(torch.tensor([-1.0, 0.5, 1.5]))) - 2.0 / 3) < 1e-6


def test_psnr():
    a = torch.zeros(4, 3)
    assert abs(L.psnr(a + 0.1, a) - 20.0) < 1e-4


def _silhouette_losses(radius: float, s: float):
    """Both mask losses for rays grazing a sphere (true radius 0.3) at offsets on both sides of its rim."""
    from neudon_core.render.density import alpha_for
    from neudon_core.render.volume import weights_from_alpha

    true_r = 0.3
    y = true_r + torch.linspace(-0.02, 0.02, 41)  # closest approach of each ray to the centre
    mask = y < true_r
    t = torch.linspace(-0.6, 0.6, 2401)
    p = torch.stack([t[None].expand(len(y), -1), y[:, None].expand(-1, len(t))], -1)
    r = p.norm(dim=-1)
    f = r - radius
    fprime = p[..., 0] / r  # grad f . d for d = +x
    delta = torch.full_like(f, float(t[1] - t[0]))
    w, _ = weights_from_alpha(alpha_for("tuvr", f, fprime, delta, torch.tensor(s)))
    return L.mask_sdf_bce(f, mask, s).item(), L.mask_bce(w.sum(1), mask).item()


def test_mask_sdf_loss_is_unbiased_at_silhouettes():
    # scan the model sphere's radius: the zero-level loss is smallest at the true radius, the opacity loss
    # (the density's halo widens the silhouette) at a smaller one
    s = 0.008
    radii = [0.3 + k * 0.0005 for k in range(-10, 11)]
    sdf_l, opa_l = zip(*(_silhouette_losses(rad, s) for rad in radii))
    best_sdf = radii[min(range(len(radii)), key=sdf_l.__getitem__)]
    best_opa = radii[min(range(len(radii)), key=opa_l.__getitem__)]
    assert abs(best_sdf - 0.3) < 0.0006  # one scan step
    assert best_opa < 0.3 - 0.001


def test_smoothness_forms_order_in_the_angle():
    """Eq. 11 grows with the fourth power of the angle between neighbouring normals, the l2 form with the second:
    a gentle bulge (0.01 rad) costs eq. 11 2.5e-9 and the l2 form 1e-4."""
    import math

    th = 0.01
    n0 = torch.tensor([[0.0, 0.0, 1.0]])
    n1 = torch.tensor([[math.sin(th), 0.0, math.cos(th)]])
    assert float(L.smoothness(n0, n1)) == pytest.approx(th**4 / 4, rel=1e-2)
    assert float(L.smoothness(n0, n1, form="l2")) == pytest.approx(th**2, rel=1e-2)
    assert float(L.smoothness(n0, n0, form="l2")) == 0.0
