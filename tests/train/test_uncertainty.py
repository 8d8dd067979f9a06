"""The uncertainty modules as the paper has them: the scale bound per stage, per-draw Monte Carlo colours,
phi_u frozen with its inputs in stage 2, and the mesh's variance in world units."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from torch import nn

from neudon_core.errors import ConfigError
from neudon_core.method import schedules as S
from neudon_core.method.stages import switch_step
from neudon_core.render.renderer import RenderState, render_rays
from neudon_core.scene.model import Scene
from neudon_core.train import resolve_config
from neudon_core.train.trainer import Trainer

from helpers import TINY


# ---- the scale bound ---------------------------------------------------------------------------------

@pytest.mark.parametrize("profile", ["paper", "cpu"])
def test_scale_bound_falls_from_infinity_in_each_stage(profile):
    cfg = resolve_config("neudonatello", profile, 1000)
    sw, n = switch_step(cfg), cfg.train.iters
    end1, end2 = cfg.schedule.s_bound_ends
    b = [S.s_bound(cfg, k) for k in range(n)]
    assert b[0] > 1e6 and b[sw] > 1e6  # infinite (or astronomically large) at the start of both stages
    assert b[sw - 1] == pytest.approx(end1) and b[n - 1] == pytest.approx(end2)
    assert all(x >= y for x, y in zip(b[: sw - 1], b[1:sw]))  # falls through stage 1
    assert all(x >= y for x, y in zip(b[sw : n - 1], b[sw + 1 :]))  # and again through stage 2
    # the bound passes s_u's initial value only past the first quarter of a stage: phi_s is free before
    assert b[sw // 4] > cfg.schedule.s_start


def test_profiles_change_only_the_bound_ends_and_lengths():
    paper, cpu = resolve_config("neudonatello", "paper"), resolve_config("neudonatello", "cpu")
    assert paper.schedule.s_bound_ends == (0.01, 3e-4)
    for frac in (0.3, 0.6, 0.9):  # same shape: bound / end at the same progress through the stage
        kp, kc = int(frac * switch_step(paper)), int(frac * switch_step(cpu))
        rp = S.s_bound(paper, kp) / paper.schedule.s_bound_ends[0]
        rc = S.s_bound(cpu, kc) / cpu.schedule.s_bound_ends[0]
        assert rp == pytest.approx(rc, rel=2e-2)


def test_learned_global_scale_has_no_bound():
    assert math.isinf(S.s_bound(resolve_config("neus", "cpu", 100), 50))


def test_phi_s_gets_gradient_and_samples_sit_below_the_bound(tiny_scene):
    cfg = resolve_config("neudonatello", "cpu", 200, TINY)  # a stage 1 of 30 steps: infinite at its first
    tr = Trainer(Scene.load(tiny_scene), cfg, torch.device("cpu"))
    rec = tr.step()
    g = tr.fields.scale.lin.weight.grad
    assert g is not None and float(g.abs().sum()) > 0
    assert rec["s_free"] == 1.0 and rec["s_bound"] is None  # infinite bound: every sample free
    tr.step_i = switch_step(cfg) - 1  # the end of stage 1: the bound binds most samples
    rec = tr.step()
    assert rec["s_bound"] == pytest.approx(0.01) and rec["s_free"] < 1.0


# ---- Monte Carlo colours from the draws' normals --------------------------------------------------------

class _ShadedAlbedo(nn.Module):
    """Constant albedo, Lambertian shading by the normal: colour varies only with the normal."""

    light = torch.tensor([0.6, 0.0, -0.8])

    def forward(self, x, z, normal, view_dir, ids):
        shade = (0.5 + 0.5 * (normal @ self.light)).clamp(0, 1)
        return 0.7 * shade[:, None].expand(-1, 3)

    def forward_draws(self, x, z, normal, normals_n, view_dir, ids, frozen=False):
        shade = (0.5 + 0.5 * (normals_n @ self.light)).clamp(0, 1)
        return 0.7 * shade[..., None].expand(*normals_n.shape[:2], 3)


class _VaryingVariance(nn.Module):
    """beta_f^2 = k (1.5 + x_0)^2: spatially varying, so grad beta_f is k-proportional (and nonzero)."""

    def __init__(self, k: float):
        super().__init__()
        self.k = k

    def forward(self, x, feats):
        return self.k * (1.5 + x[:, 0]) ** 2 + 1e-12


def _plane_fields(colors: str):
    """The wall z = 0 seen from z = -2 (f = -z): one normal everywhere, so only the draws' normals can
    change a constant-albedo colour."""
    from neudon_core.fields.fieldset import FieldSet
    from neudon_core.fields.geometry import GeometryNet

    class Plane(GeometryNet):  # the heads every lookup path (points, stencil taps) reads the SDF from
        def _head(self, x, feats):
            return None, -x[:, 2], torch.zeros(x.shape[0], self.z_dim)

        def _sdf_head(self, x, feats):
            return -x[:, 2]

    cfg = resolve_config("neudonatello", "cpu", 100, TINY + ["proposal.enabled=false", "proposal.n_final=64",
                                                            f"render.mc_colors={colors}"])
    fields = FieldSet(cfg, 1, "object")
    fields.geometry = Plane(fields.geometry.grid.cfg, hidden=16, z_dim=16)
    fields.color = _ShadedAlbedo()
    return fields, cfg


def _beta_c(fields, cfg, st) -> float:
    torch.manual_seed(1)
    o = torch.tensor([[0.0, 0.0, -2.0]]) + 0.2 * torch.randn(64, 3) * torch.tensor([1.0, 1.0, 0.0])
    d = torch.nn.functional.normalize(torch.tensor([[0.0, 0.0, 1.0]]) + 0.05 * torch.randn(64, 3), dim=-1)
    near, far = torch.full((64,), 1.5), torch.full((64,), 3.0)
    with torch.no_grad():
        out = render_rays(fields, o, d, near, far, None, st, cfg)
    return float(out.rgb_var.mean())


@pytest.mark.parametrize("colors", ["per_draw", "mean"])
def test_mc_colour_variance_sees_constant_albedo_only_with_per_draw_normals(colors):
    fields, cfg = _plane_fields(colors)
    st = RenderState(mc=True, s_bound=0.01, training=False, num_step_min=1e-3, num_taps=4, n_mc=64)
    vals = []
    for k in (1e-6, 1e-5, 1e-4):
        fields.uncertainty = _VaryingVariance(k)
        vals.append(_beta_c(fields, cfg, st))
    if colors == "per_draw":  # beta_C^2 ~ (0.7 * 0.5 * 0.6)^2 k: grows with beta_f^2
        assert vals[0] > 0 and vals[0] < vals[1] < vals[2], vals
        assert 3 < vals[1] / vals[0] < 30 and 3 < vals[2] / vals[1] < 30, vals
    else:  # the mean field's colour for every draw: a constant-albedo wall leaves beta_C ~ 0
        assert max(vals) < 1e-9, vals


def test_colour_draws_equal_full_forwards():
    from neudon_core.fields.color import ColorNet

    torch.manual_seed(0)
    net = ColorNet(8, 3, hidden=16, layers=2, appearance_dim=4, dir_freq=2)
    x, z, d = torch.randn(5, 3), torch.randn(5, 8), torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    n0 = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    nd = torch.nn.functional.normalize(n0[:, None] + 0.3 * torch.randn(5, 4, 3), dim=-1)
    ids = torch.tensor([0, 1, 2, 1, 0])
    got = net.forward_draws(x, z, n0, nd, d, ids)
    want = torch.stack([net(x, z, nd[:, j], d, ids) for j in range(4)], 1)
    torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(net.forward_draws(x, z, n0, nd, d, ids, frozen=True), want, atol=1e-6, rtol=1e-5)


def _colour_variance_grads(nll_to: str) -> dict[str, bool]:
    """Which modules beta_C^2 (what the NLL reads from the draws) sends gradient to, in stage 1."""
    from neudon_core.fields.fieldset import FieldSet

    cfg = resolve_config("neudonatello", "cpu", 100, TINY + ["proposal.enabled=false", "proposal.n_final=64",
                                                            f"loss.nll_to={nll_to}"])
    torch.manual_seed(0)
    fields = FieldSet(cfg, 1, "object")
    o = torch.tensor([[0.0, 0.0, -2.0]]) + 0.1 * torch.randn(32, 3)
    d = torch.nn.functional.normalize(torch.tensor([[0.0, 0.0, 1.0]]) + 0.1 * torch.randn(32, 3), dim=-1)
    st = RenderState(mc=True, training=True, num_step_min=1e-3, num_taps=4, n_mc=8)  # the bound: infinite
    out = render_rays(fields, o, d, torch.full((32,), 0.5), torch.full((32,), 3.5), None, st, cfg)
    out.rgb_var.sum().backward()
    got = {}
    for name in ("geometry", "color", "scale", "uncertainty"):
        grads = [p.grad for p in getattr(fields, name).parameters() if p.grad is not None]
        got[name] = any(float(g.abs().sum()) > 0 for g in grads)
    return got


def test_nll_reaches_the_mean_field_in_the_paper_and_only_phi_u_with_nll_to_variance():
    assert _colour_variance_grads("all") == {"geometry": True, "color": True, "scale": True, "uncertainty": True}
    assert _colour_variance_grads("variance") == {"geometry": False, "color": False, "scale": False,
                                                  "uncertainty": True}


def test_image_noise_takes_the_residual_floor_in_the_nll(tiny_scene):
    cfg = resolve_config("neudonatello", "cpu", 200, TINY + ["loss.nll_noise=0.05"])
    tr = Trainer(Scene.load(tiny_scene), cfg, torch.device("cpu"))
    noise = tr.fields.noise.log_sigma
    assert any(p is noise for g in tr.optimizer.param_groups for p in g["params"])
    rec = tr.step()
    assert noise.grad is not None and float(noise.grad.abs().sum()) > 0
    assert rec["noise_sigma"] == pytest.approx(0.05, rel=0.05)  # one step of lr 1e-2 from its start
    # the paper's NLL has none, and the faithful preset keeps it off
    assert Trainer(Scene.load(tiny_scene), resolve_config("neudonatello", "cpu", 200, TINY),
                   torch.device("cpu")).fields.noise is None


def test_nll_to_is_validated():
    with pytest.raises(ConfigError, match="nll_to"):
        resolve_config("neudonatello", "cpu", 100, ["loss.nll_to=geometry"])
    with pytest.raises(ConfigError, match="nll_noise"):
        resolve_config("neudonatello", "cpu", 100, ["loss.nll_noise=-1"])


# ---- stage 2 freezes phi_u and the features it reads ------------------------------------------------------

def test_stage_switch_freezes_phi_u_and_its_features(tiny_scene):
    cfg = resolve_config("neudonatello", "cpu", 12, TINY)
    tr = Trainer(Scene.load(tiny_scene), cfg, torch.device("cpu"))
    f = tr.fields
    x = torch.rand(256, 3) - 0.5
    for _ in range(switch_step(cfg)):
        tr.step()
    assert not bool(f.unc_frozen)
    tr.step()  # first stage-2 step: phi_u frozen, the copy taken
    assert bool(f.unc_frozen) and not any(p.requires_grad for p in f.uncertainty.parameters())
    with torch.no_grad():
        v0 = f.variance(x, f.geometry(x)[2]).clone()
        u0 = {k: v.clone() for k, v in f.uncertainty.state_dict().items()}
    table0 = f.geometry.grid.state_dict()
    table0 = {k: v.clone() for k, v in table0.items()}
    for _ in range(4):
        tr.step()
    moved = max(float((table0[k] - v).abs().max()) for k, v in f.geometry.grid.state_dict().items())
    assert moved > 0  # the geometry grid keeps training in stage 2
    with torch.no_grad():
        v1 = f.variance(x, f.geometry(x)[2])
    assert all(torch.equal(u0[k], v) for k, v in f.uncertainty.state_dict().items())
    torch.testing.assert_close(v1, v0)  # so phi_u's output does not move either


def test_live_features_option_and_old_checkpoints_load():
    from neudon_core.fields.fieldset import FieldSet

    cfg = resolve_config("neudonatello", "cpu", 100, TINY + ["model.unc_features=live"])
    assert FieldSet(cfg, 2, "object").unc_grid is None
    cfg = resolve_config("neudonatello", "cpu", 100, TINY)
    a = FieldSet(cfg, 2, "object")
    old = {k: v for k, v in a.state_dict().items() if not k.startswith("unc_grid.") and k != "unc_frozen"}
    b = FieldSet(cfg, 2, "object")
    b.load_state_dict(old)  # a run from before the copy existed reads the grid live
    assert not bool(b.unc_frozen)


# ---- the mesh's variance ---------------------------------------------------------------------------------

def test_mesh_variance_is_written_in_world_units():
    import numpy as np

    from neudon_core.mesh.runs import world_variance

    v = np.array([1e-4, 4e-4], dtype=np.float32)
    # normalised = (world - c) * scale: a world length is 1/scale normalised lengths
    np.testing.assert_allclose(world_variance(v, 0.5), v * 4.0, rtol=1e-6)


# ---- the diagnostics ---------------------------------------------------------------------------------

def test_spearman_and_part_labels():
    import numpy as np

    from neudon_core.bench.uncertainty import spearman, textureless_labels

    x = np.arange(20.0)
    assert spearman(x, x**3) == pytest.approx(1.0) and spearman(x, -x) == pytest.approx(-1.0)
    assert spearman(x, np.ones(20)) is None
    # the room: a wall point (normal along x) is plain, a floor point (normal +z) has planks
    from neudon_core.synthetic.geometry import ROOM_HI, ROOM_LO

    lo, hi = np.asarray(ROOM_LO), np.asarray(ROOM_HI)
    mid = 0.5 * (lo + hi)
    wall = np.array([[lo[0], mid[1], mid[2] + 0.3 * (hi[2] - mid[2])]])
    floor = np.array([[mid[0] + 0.05, lo[1] + 0.1, lo[2]]])
    lab = textureless_labels("room", np.r_[wall, floor], np.array([[1.0, 0, 0], [0, 0, 1.0]]))
    assert lab.tolist() == [True, False]
    assert textureless_labels("dtu", wall, wall) is None


@pytest.mark.e2e
def test_bench_uncertainty_on_a_tiny_meshed_run(tiny_scene, tmp_path):
    from neudon_core.bench.uncertainty import UncertaintyBenchConfig, run_uncertainty_bench
    from neudon_core.mesh.runs import mesh_run
    from neudon_core.train import fit

    run = tmp_path / "run"
    fit(tiny_scene, run, resolve_config("neudonatello", "cpu", 16, TINY + ["train.stage_switch=0.5"]), show_progress=False)
    mesh_run(run, progress=False, res=48)
    rep = run_uncertainty_bench(UncertaintyBenchConfig(run=run, views=1, width=24))
    assert rep["vertices"] > 0 and rep["spearman_var_error"] is not None
    assert {p["part"] for p in rep["parts"]} <= {"textured", "textureless"} and rep["parts"]
    assert [s["stage"] for s in rep["stages"]] == [1, 2] and rep["stages"][0]["s_free"] is not None
    assert len(rep["views"]) == 1 and Path(rep["views"][0]["picture"]).is_file()
    assert (Path(rep["out"]) / "uncertainty.json").is_file()


# ---- our extension: the variance the colour cannot rule out ------------------------------------------------

class _Stripes(_ShadedAlbedo):
    """Albedo striped along x: moving the wall moves a tilted ray's hit across the stripes."""

    def forward(self, x, z, normal, view_dir, ids):
        return (0.5 + 0.4 * torch.sin(40.0 * x[:, :1])).expand(-1, 3)


def test_colour_sensitivity_is_zero_on_a_plain_wall_and_not_on_a_textured_one():
    from neudon_core.render.renderer import render_rays

    st = RenderState(mc=True, s_bound=0.01, training=False, num_step_min=1e-3, num_taps=4, n_mc=8)
    sens = {}
    for name, colour in (("plain", _ShadedAlbedo()), ("stripes", _Stripes())):
        fields, cfg = _plane_fields("mean")
        cfg.loss.ambiguity = 0.01
        fields.color = colour
        fields.uncertainty = _VaryingVariance(1e-5)
        torch.manual_seed(2)
        o = torch.tensor([[0.0, 0.0, -2.0]]) + 0.2 * torch.randn(32, 3) * torch.tensor([1.0, 1.0, 0.0])
        d = torch.nn.functional.normalize(torch.tensor([[0.5, 0.0, 1.0]]) + 0.05 * torch.randn(32, 3), dim=-1)
        with torch.no_grad():
            out = render_rays(fields, o, d, torch.full((32,), 1.5), torch.full((32,), 3.5), None, st, cfg)
        sens[name] = float(out.colour_sensitivity.mean())
    assert sens["plain"] < 1e-4 and sens["stripes"] > 1.0, sens


def test_ambiguity_target_is_large_where_the_colour_is_insensitive():
    from neudon_core.train.losses import ambiguity

    logv = torch.log(torch.full((2,), 1e-4)).requires_grad_(True)
    pred, gt = torch.full((2, 3), 0.5), torch.full((2, 3), 0.5)
    loss = ambiguity(logv, pred, gt, torch.tensor([1e-4, 10.0]), floor=0.01, cap=1e-2)
    loss.backward()
    assert logv.grad[0] < 0 < logv.grad[1]  # raise the insensitive ray's variance, lower the sensitive one's


@pytest.mark.parametrize("mid", [2.0, 10.0])
def test_scale_bound_mid_sets_the_shape(mid):
    cfg = resolve_config("neudonatello", "cpu", 1000, [f"schedule.s_bound_mid={mid}"])
    sw, n = switch_step(cfg), cfg.train.iters
    half = sw + (n - sw) // 2 - 1  # p = 0.5 in stage 2
    assert S.s_bound(cfg, half) == pytest.approx(mid * cfg.schedule.s_bound_ends[-1], rel=1e-6)
    assert S.s_bound(cfg, sw) > 1e6  # still from infinity


def test_scale_bound_mid_must_exceed_one():
    with pytest.raises(ConfigError, match="s_bound_mid"):
        resolve_config("neudonatello", "cpu", 100, ["schedule.s_bound_mid=1"])
