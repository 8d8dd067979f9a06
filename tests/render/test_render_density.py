"""Densities, compositing, sampling and the Monte Carlo colour variance against their formulas."""

from __future__ import annotations

import math

import torch

from neudon_core.render.density import alpha_from_density, neus_alpha, tuvr_density, volsdf_density
from neudon_core.render.rays import near_far_box, near_far_sphere
from neudon_core.render.sampling import distortion_loss, interlevel_loss, sample_pdf, uniform_edges
from neudon_core.render.volume import mc_color_variance, mc_sdf_draws, weights_from_alpha


def test_volsdf_matches_formula():
    f = torch.tensor([-0.3, -0.01, 0.0, 0.02, 0.5])
    s = 0.05
    want = [1 / s * (1 - 0.5 * math.exp(v / s)) if v < 0 else 1 / (2 * s) * math.exp(-v / s) for v in f.tolist()]
    assert torch.allclose(volsdf_density(f, torch.tensor(s)), torch.tensor(want), rtol=1e-6)


def test_tuvr_matches_formula_and_clamps_fprime():
    f = torch.tensor([-0.2, -0.02, 0.0, 0.03, 0.4])
    fp = torch.tensor([0.5, -1.0, 0.3, -0.01, 2.0])  # -0.01 is clamped to 0.1
    s = 0.1
    want = []
    for v, d in zip(f.tolist(), fp.tolist()):
        g = v / max(abs(d), 0.1)
        want.append(1 / s * math.exp(-g / s) if v >= 0 else 2 / s * (1 - 0.5 * math.exp(g / s)))
    assert torch.allclose(tuvr_density(f, fp, torch.tensor(s), 0.1), torch.tensor(want), rtol=1e-6)
    # continuous at f = 0 and different from VolSDF there (factor 2)
    assert torch.allclose(tuvr_density(torch.tensor([0.0]), torch.tensor([1.0]), torch.tensor(s)), torch.tensor([1 / s]))


def test_neus_alpha_matches_formula():
    f, cos, delta, s = torch.tensor([0.05]), torch.tensor([-0.8]), torch.tensor([0.1]), torch.tensor(0.02)
    prev, nxt = torch.sigmoid((f + 0.8 * 0.05) / s), torch.sigmoid((f - 0.8 * 0.05) / s)
    assert torch.allclose(neus_alpha(f, cos, delta, s), ((prev - nxt + 1e-5) / (prev + 1e-5)).clamp(0, 1))


def test_compositing_matches_product():
    sigma = torch.tensor([[0.5, 2.0, 10.0]])
    delta = torch.tensor([[0.1, 0.2, 0.3]])
    a = alpha_from_density(sigma, delta)
    w, t_last = weights_from_alpha(a)
    a0, a1, a2 = a[0].tolist()
    want = torch.tensor([[a0, (1 - a0) * a1, (1 - a0) * (1 - a1) * a2]])
    assert torch.allclose(w, want, atol=1e-6)
    assert abs(float(t_last) - (1 - a0) * (1 - a1) * (1 - a2)) < 1e-6


def _ray(n=64):
    t = torch.linspace(0.5, 1.5, n + 1)
    mids = 0.5 * (t[1:] + t[:-1])
    f = (1.0 - mids)[None]  # surface at t = 1
    delta = (t[1:] - t[:-1])[None]
    rgb = torch.stack([mids, 1 - mids, 0.5 * mids], -1)[None]  # colour changes along the ray
    return f, delta, rgb


def test_mc_variance_vanishes_and_grows_with_beta():
    torch.manual_seed(0)
    f, delta, rgb = _ray()
    s = torch.tensor(0.01)
    out = []
    for beta in (0.0, 1e-3, 1e-2, 5e-2, 1e-1):
        fn = mc_sdf_draws(f, torch.full_like(f, beta**2), 400)
        an = alpha_from_density(volsdf_density(fn, s), delta[..., None])
        out.append(float(mc_color_variance(an, rgb, None)))
    assert out[0] == 0.0
    assert out[1] < 1e-5
    assert all(b > a for a, b in zip(out, out[1:])), out


def test_mc_draws_are_one_batched_op_and_reparameterised():
    f = torch.zeros(3, 5)
    var = torch.full((3, 5), 0.04, requires_grad=True)
    fn = mc_sdf_draws(f, var, 7)
    assert fn.shape == (3, 5, 7)
    fn.pow(2).sum().backward()
    assert var.grad is not None and var.grad.abs().sum() > 0


def test_sphere_and_box_bounds():
    o = torch.tensor([[0.0, 0.0, -3.0], [0.0, 2.0, -3.0]])
    d = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    near, far, hit = near_far_sphere(o, d)
    assert torch.allclose(near[:1], torch.tensor([2.0])) and torch.allclose(far[:1], torch.tensor([4.0]))
    assert hit.tolist() == [True, False] and float(far[1] - near[1]) < 1e-2
    near, far, hit = near_far_box(torch.zeros(1, 3), torch.tensor([[1.0, 0.0, 0.0]]))
    assert torch.allclose(far, torch.tensor([1.0])) and bool(hit[0])


def test_pdf_sampling_concentrates_and_interlevel():
    torch.manual_seed(0)
    edges = uniform_edges(torch.tensor([0.0]), torch.tensor([1.0]), 32, False)
    w = torch.zeros(1, 32)
    w[0, 20] = 1.0
    new = sample_pdf(edges, w, 16, stratified=True)
    mids = 0.5 * (new[:, 1:] + new[:, :-1])
    inside = ((mids >= edges[0, 20]) & (mids <= edges[0, 21])).float().mean()
    assert inside > 0.7
    assert torch.all(new[:, 1:] >= new[:, :-1])
    # proposal equal to the final weights on the same bins: no interlevel loss; a wrong proposal: positive
    assert float(interlevel_loss(edges, w, edges, w)) < 1e-6
    wrong = torch.zeros(1, 32)
    wrong[0, 5] = 1.0
    assert float(interlevel_loss(edges, w, edges, wrong)) > 0.5


def test_median_depth_is_not_quantised_to_the_samples():
    from neudon_core.render.renderer import median_depth

    edges = torch.linspace(0.0, 1.0, 11)[None].repeat(2, 1)
    w = torch.zeros(2, 10)
    w[0, 4] = 1.0  # all weight in [0.4, 0.5]: half of it at 0.45
    w[1, 4], w[1, 5] = 0.3, 0.3  # opacity 0.6: half of it (0.3) reached at the end of [0.4, 0.5]
    torch.testing.assert_close(median_depth(w, edges), torch.tensor([0.45, 0.5]))


def test_distortion_loss_prefers_one_short_interval():
    """Mip-NeRF 360 eq. 15: all weight in one bin costs w^2 * width / 3; the same weight split between two far
    bins costs the pairwise distance on top, and the closed form matches a brute-force sum."""
    edges = torch.linspace(0.0, 1.0, 9)[None]
    one = torch.zeros(1, 8)
    one[0, 3] = 1.0
    two = torch.zeros(1, 8)
    two[0, 0] = two[0, 7] = 0.5
    assert math.isclose(float(distortion_loss(edges, one)), 0.125 / 3, rel_tol=1e-5)
    mids = 0.5 * (edges[0, 1:] + edges[0, :-1])
    brute = sum(float(two[0, i] * two[0, j] * abs(mids[i] - mids[j])) for i in range(8) for j in range(8))
    brute += float((two[0] ** 2).sum()) * 0.125 / 3
    assert math.isclose(float(distortion_loss(edges, two)), brute, rel_tol=1e-5)
    assert float(distortion_loss(edges, two)) > 5 * float(distortion_loss(edges, one))
