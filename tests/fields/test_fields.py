"""Fields: geometric init vs an exact sphere, analytic vs numerical vs autograd gradients, Lipschitz, scale."""

from __future__ import annotations

import pytest
import torch

from neudon_core.fields.color import ColorNet, LipschitzLinear
from neudon_core.fields.geometry import GeometryNet
from neudon_core.fields.encoding import HashGridConfig
from neudon_core.fields.scale import ScaleNet
from neudon_core.fields.uncertainty import UncertaintyNet

SPEC = HashGridConfig(n_levels=4, n_features=2, log2_table=12, base_res=8, finest_res=64, init_scale=1e-4)


def _shell_points(n=2000):
    torch.manual_seed(1)
    d = torch.nn.functional.normalize(torch.randn(n, 3), dim=-1)
    return d * (0.2 + 0.7 * torch.rand(n, 1))


@pytest.mark.parametrize("impl", ["reference", "fast"])
@pytest.mark.parametrize("inside_out", [False, True])
def test_geometric_init_gradients_agree_with_sphere(impl, inside_out):
    torch.manual_seed(0)
    geo = GeometryNet(SPEC, hidden=256, z_dim=32, sphere_radius=0.5, inside_out=inside_out, grid_impl=impl)
    x = _shell_points()
    exact_f = x.norm(dim=-1) - 0.5
    exact_g = torch.nn.functional.normalize(x, dim=-1)
    if inside_out:
        exact_f, exact_g = -exact_f, -exact_g
    with torch.no_grad():
        f, _, _, g_an = geo.forward_with_grad(x)
        g_num, _, _ = geo.numerical_grad(x, torch.full((x.shape[0],), 1e-3))
        g_tet, _, _ = geo.numerical_grad(x, torch.full((x.shape[0],), 1e-3), taps=4)
    # the init is an approximate sphere: sign, shape and normals follow it
    assert (f - exact_f).abs().mean() < 0.1
    assert (torch.sign(f) == torch.sign(exact_f)).float()[exact_f.abs() > 0.15].mean() > 0.99
    assert torch.nn.functional.cosine_similarity(g_an, exact_g).mean() > 0.98
    assert torch.nn.functional.cosine_similarity(g_num, exact_g).mean() > 0.98
    assert (g_an - g_num).abs().max() < 5e-3
    assert (g_an - g_tet).abs().max() < 5e-3


def test_tetrahedron_stencil_is_exact_for_linear_functions():
    class Linear(GeometryNet):
        def sdf_and_features(self, x):
            return x @ torch.tensor([0.3, -1.2, 2.0]) + 0.7, torch.zeros(x.shape[0], 2)

    geo = Linear(SPEC, hidden=8, z_dim=4)
    x = _shell_points(100)
    step = 0.05 * torch.rand(100) + 1e-3
    for taps in (4, 6):
        g, _, _ = geo.numerical_grad(x, step, taps=taps)
        assert torch.allclose(g, torch.tensor([0.3, -1.2, 2.0]).expand(100, 3), atol=1e-4)
    with pytest.raises(ValueError):
        geo.numerical_grad(x, step, taps=5)


def _trained_looking_geometry(impl: str) -> GeometryNet:
    torch.manual_seed(0)
    geo = GeometryNet(SPEC, hidden=32, z_dim=8, grid_impl=impl)
    with torch.no_grad():
        geo.grid.table.normal_(0, 0.1)
        geo.lin1.weight[:, 3:].normal_(0, 0.3)  # the init zeroes these; training does not
    return geo


@pytest.mark.parametrize("impl", ["reference", "fast"])
def test_one_lookup_for_points_and_taps_equals_two(impl):
    geo = _trained_looking_geometry(impl)
    x = _shell_points(300)
    step = 0.02 * torch.rand(300) + 1e-3
    params = [geo.grid.table, geo.lin1.weight]
    outs = []
    for fused in (False, True):
        if fused:
            f, z, feats, g, _, taps = geo.forward_numerical(x, step, taps=4, tap_feats=True)
        else:
            f, z, feats = geo(x)
            g, _, taps = geo.numerical_grad(x, step, taps=4, tap_feats=True)
        loss = (f**2).sum() + z.sum() + ((g.norm(dim=-1) - 1) ** 2).sum() + taps[1].sum()
        grads = [t.to_dense() for t in torch.autograd.grad(loss, params)]
        outs.append((f, z, g, taps[0], taps[1], *grads))
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("impl", ["reference", "fast"])
def test_analytic_gradient_equals_autograd_after_training_noise(impl):
    geo = _trained_looking_geometry(impl)
    x = _shell_points(500).requires_grad_(True)
    f = geo.sdf(x)
    g_auto = torch.autograd.grad(f.sum(), x)[0]
    _, _, _, g_an = geo.forward_with_grad(x.detach())
    assert torch.allclose(g_an, g_auto, atol=1e-4)
    # and the analytic gradient trains the table with one ordinary backward
    ((g_an.norm(dim=-1) - 1) ** 2).mean().backward()
    assert geo.grid.table.grad is not None and geo.grid.table.grad.abs().sum() > 0


def test_lipschitz_rows_bounded_and_loss_is_product():
    torch.manual_seed(0)
    layer = LipschitzLinear(10, 6)
    with torch.no_grad():
        layer.kappa.fill_(-1.0)  # softplus(-1) ~ 0.31: forces a rescale
    x = torch.eye(10)
    w_hat = layer(x).T - layer.lin.bias[:, None]  # columns of the effective matrix
    assert torch.all(w_hat.abs().sum(1) <= layer.bound() + 1e-5)
    net = ColorNet(z_dim=4, n_images=3, hidden=8, layers=2, appearance_dim=2, dir_freq=1)
    prod = torch.ones(())
    for lyr in net.layers:
        prod = prod * torch.nn.functional.softplus(lyr.kappa)
    assert torch.allclose(net.lipschitz_loss(), prod)
    out = net(torch.zeros(5, 3), torch.zeros(5, 4), torch.zeros(5, 3), torch.ones(5, 3), None)
    assert out.shape == (5, 3) and torch.all((out > 0) & (out < 1))


def test_exposure_is_a_gain_and_offset_per_image_and_the_mean_at_held_out_views():
    torch.manual_seed(0)
    plain = ColorNet(z_dim=4, n_images=3, hidden=8, layers=2, appearance_dim=0, dir_freq=1)
    net = ColorNet(z_dim=4, n_images=3, hidden=8, layers=2, appearance_dim=0, dir_freq=1, exposure=True)
    net.load_state_dict({**plain.state_dict(), "exposure": torch.zeros(3, 6)})
    x, z, n, d = torch.randn(6, 3), torch.randn(6, 4), torch.randn(6, 3), torch.randn(6, 3)
    ids = torch.tensor([0, 1, 2, 0, 1, 2])
    assert torch.allclose(net(x, z, n, d, ids), plain(x, z, n, d, ids))  # starts as the identity
    with torch.no_grad():
        net.exposure.copy_(torch.tensor([[0.1, 0.0, -0.2, 0.0, 0.05, 0.0], [0.0] * 6, [-0.1, 0.3, 0.0, 0.02, 0.0, -0.1]]))
    base = plain(x, z, n, d, ids)
    e = net.exposure[ids]
    assert torch.allclose(net(x, z, n, d, ids), base * torch.exp(e[:, :3]) + e[:, 3:], atol=1e-6)
    m = net.exposure.mean(0)
    assert torch.allclose(net(x, z, n, d, None), plain(x, z, n, d, None) * torch.exp(m[:3]) + m[3:], atol=1e-6)
    draws = torch.nn.functional.normalize(torch.randn(6, 4, 3), dim=-1)  # the Monte Carlo colours get it too
    per_draw = net.forward_draws(x, z, n, draws, d, ids)
    one = torch.stack([net(x, z, draws[:, k], d, ids) for k in range(4)], 1)
    assert torch.allclose(per_draw, one, atol=1e-5)
    net(x, z, n, d, ids).sum().backward()
    assert net.exposure.grad[:, :3].abs().sum() > 0 and net.exposure.grad[:, 3:].abs().sum() > 0


@pytest.mark.parametrize("cond,dim", [("position", 8), ("position+direction", 8 + 3 + 12),
                                      ("position+direction+uncertainty", 8 + 3 + 12 + 1)])
def test_scale_conditioning_inputs(cond, dim):
    net = ScaleNet(8, cond, init=0.1, floor=1e-3)
    assert net.lin.in_features == dim
    s = net(torch.randn(4, 8), torch.nn.functional.normalize(torch.randn(4, 3), dim=-1), torch.full((4,), 1e-4))
    assert torch.all(s > 1e-3) and torch.allclose(s, torch.full_like(s, 0.1), rtol=0.2)


def test_uncertainty_positive_with_floor():
    net = UncertaintyNet(in_feats=6, hidden=16, layers=2, floor=1e-6, init_var=1e-4)
    v = net(torch.randn(50, 3), torch.randn(50, 6))
    assert torch.all(v >= 1e-6) and torch.allclose(v.mean(), torch.tensor(1e-4), rtol=0.2)


def test_indoor_init_sphere_encloses_every_camera():
    """Cameras that start on the solid side never free themselves (the built-in room's old failure)."""
    from neudon_core.fields.fieldset import FieldSet
    from neudon_core.method.config import resolve_config

    cfg = resolve_config("baseline", "cpu")  # 64-wide: the noisiest init
    gen = torch.Generator().manual_seed(3)
    cams = (torch.rand(96, 3, generator=gen) * 2 - 1) * torch.tensor([0.6, 0.45, 0.22])
    torch.manual_seed(0)
    fs = FieldSet(cfg, 8, "indoor", cams.numpy())
    with torch.no_grad():
        f = fs.geometry.sdf(cams).ravel()
    assert (f > 0).all(), f"{(f <= 0).sum()} cameras start inside the solid"
    cfg.model.indoor_radius = 0.5  # the old fixed radius: some cameras start inside
    torch.manual_seed(0)
    with torch.no_grad():
        f_old = FieldSet(cfg, 8, "indoor", cams.numpy()).geometry.sdf(cams).ravel()
    assert (f_old <= 0).any()
