"""`neudon fit`: stages, presets, resume, checkpoints, NaN guard, bad input (tiny scene, a few steps)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from neudon_core.errors import ConfigError, InputError, TrainingError
from neudon_core.fields.surface import SurfaceField
from neudon_core.runs import checkpoint_path
from neudon_core.scene.model import Scene
from neudon_core.train import config_diff, fit, resolve_config
from neudon_core.train import trainer as trainer_mod
from neudon_core.checkpoint import load_checkpoint, load_surface_field
from neudon_core.method.config import PRESETS
from neudon_core.method.stages import stage_settings, switch_step
from neudon_core.train.trainer import Trainer

from helpers import TINY


def tiny(preset="neudonatello", iters=20, extra=()):
    return resolve_config(preset, "cpu", iters, TINY + list(extra))


def test_stage_switch_changes_exactly_what_method_lists():
    cfg = resolve_config("neudonatello", "cpu", 100)
    s1, s2 = stage_settings(cfg, 1), stage_settings(cfg, 2)
    changed = {f.name for f in dataclasses.fields(s1) if getattr(s1, f.name) != getattr(s2, f.name)}
    assert changed == {"density", "grad_mode", "nll", "bias", "smooth", "lipschitz", "adaptive", "uncertainty_frozen"}
    assert (s1.density, s2.density) == ("volsdf", "tuvr")
    assert (s1.grad_mode, s2.grad_mode) == ("numerical", "analytic")
    assert s1.nll == 0.01 and s2.nll == 0.0 and s1.bias and not s2.bias
    assert s2.smooth == 0.005 and s2.lipschitz == 1e-5 and s1.smooth == s1.lipschitz == 0
    assert not s1.adaptive and s2.adaptive and s2.uncertainty_frozen
    assert switch_step(cfg) == 15  # the cpu profile's stage 1: 15 % of the run
    early = resolve_config("neudonatello", "cpu", 100, ["loss.smooth_stage1=0.05"])  # ours, off by default
    assert stage_settings(early, 1).smooth == 0.05 and stage_settings(early, 2).smooth == 0.005


def test_nll_gradient_reaches_uncertainty_only_in_stage1(tiny_scene):
    cfg = tiny(iters=10)
    tr = Trainer(Scene.load(tiny_scene), cfg, torch.device("cpu"))
    rec = tr.step()  # stage 1
    assert rec["stage"] == 1 and "nll" in rec
    g1 = [p.grad for p in tr.fields.uncertainty.parameters()]
    assert all(g is not None for g in g1) and sum(float(g.abs().sum()) for g in g1) > 0
    before = [p.detach().clone() for p in tr.fields.uncertainty.parameters()]
    tr.step_i = switch_step(cfg)
    rec = tr.step()  # stage 2: frozen, no NLL
    assert rec["stage"] == 2 and "nll" not in rec and "smooth" in rec and "lipschitz" in rec
    assert all(p.grad is None and not p.requires_grad for p in tr.fields.uncertainty.parameters())
    assert all(torch.equal(a, b) for a, b in zip(before, tr.fields.uncertainty.parameters()))


def test_baseline_differs_exactly_by_uncertainty_modules():
    diff = config_diff(resolve_config("baseline", "cpu"), resolve_config("neudonatello", "cpu"))
    assert set(diff) == {"model.uncertainty", "loss.adaptive", "model.scale_conditioning"}
    assert diff["model.scale_conditioning"] == ("position", "position+direction+uncertainty")


@pytest.mark.parametrize("preset", PRESETS)
def test_every_preset_runs(tiny_scene, preset):
    cfg = tiny(preset, iters=4)
    tr = Trainer(Scene.load(tiny_scene), cfg, torch.device("cpu"))
    recs = [tr.step() for _ in range(4)]
    assert all(not r.get("skipped") and r["loss"] == r["loss"] for r in recs)
    assert {r["stage"] for r in recs} == ({1} if cfg.train.stage_switch >= 1 else {1, 2})


def _params(run_dir):
    return load_checkpoint(checkpoint_path(run_dir))["fields"]


def test_resume_matches_straight_run(tiny_scene, tmp_path):
    cfg = tiny(iters=100)
    a, b = tmp_path / "straight", tmp_path / "resumed"
    fit(tiny_scene, a, cfg, show_progress=False)
    r1 = fit(tiny_scene, b, cfg, stop_at=50, show_progress=False)
    assert r1.status == "stopped" and r1.step == 50
    assert json.loads((b / "run.json").read_text())["status"] == "stopped"
    r2 = fit(tiny_scene, b, None, resume=True, show_progress=False)
    assert r2.status == "done" and r2.step == 100
    pa, pb = _params(a), _params(b)
    assert pa.keys() == pb.keys()
    worst = max(float((pa[k].float() - pb[k].float()).abs().max()) for k in pa if pa[k].numel())
    assert worst <= 1e-6, worst
    # the log has one entry per logged step, none doubled by the resume
    steps = [json.loads(line)["step"] for line in (b / "log.jsonl").read_text().splitlines()]
    assert steps == sorted(set(steps)) and steps[-1] == 100


def test_surface_field_of_a_run(tiny_scene, tmp_path):
    cfg = tiny(iters=6, extra=["train.eval_views=1", "train.preview_every=3"])
    res = fit(tiny_scene, tmp_path / "run", cfg, show_progress=False)
    assert res.psnr_test is not None and res.psnr_test > 0
    assert len(list((tmp_path / "run" / "previews").glob("*.png"))) >= 2
    field, scene = load_surface_field(tmp_path / "run")
    assert isinstance(field, SurfaceField) and scene.kind == "object"
    x = torch.rand(100, 3) - 0.5
    f, g = field.sdf_grad(x)
    assert f.shape == (100,) and g.shape == (100, 3) and torch.allclose(f, field.sdf(x), atol=1e-5)
    c = field.color(x, torch.nn.functional.normalize(g, dim=-1))
    assert c.shape == (100, 3) and torch.all((c >= 0) & (c <= 1))
    v = field.variance(x)
    assert v.shape == (100,) and torch.all(v > 0)
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert {"scene", "preset", "profile", "step", "iters", "status"} <= set(info) and info["status"] == "done"
    assert Path(info["scene"]).is_absolute()


def test_repeated_nan_stops_with_checkpoint_intact(tiny_scene, tmp_path, monkeypatch):
    cfg = tiny(iters=40, extra=["train.ckpt_every=10", "train.nan_patience=3"])
    real = trainer_mod.L.rgb_l1
    calls = {"n": 0}

    def flaky(pred, gt):
        calls["n"] += 1
        return real(pred, gt) * (float("nan") if calls["n"] > 12 else 1.0)

    monkeypatch.setattr(trainer_mod.L, "rgb_l1", flaky)
    with pytest.raises(TrainingError, match="consecutive steps gave NaN"):
        fit(tiny_scene, tmp_path / "run", cfg, show_progress=False)
    ck = load_checkpoint(checkpoint_path(tmp_path / "run"))
    assert ck["step"] == 10 and all(torch.isfinite(v).all() for v in ck["fields"].values() if v.is_floating_point())
    skipped = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert sum(1 for r in skipped if r.get("skipped")) == 3


def test_single_nan_step_is_skipped(tiny_scene, tmp_path, monkeypatch):
    cfg = tiny(iters=8)
    real = trainer_mod.L.rgb_l1
    calls = {"n": 0}

    def once(pred, gt):
        calls["n"] += 1
        return real(pred, gt) * (float("inf") if calls["n"] == 3 else 1.0)

    monkeypatch.setattr(trainer_mod.L, "rgb_l1", once)
    res = fit(tiny_scene, tmp_path / "run", cfg, show_progress=False)
    assert res.status == "done" and res.step == 8


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_saves_a_checkpoint_and_resume_is_exact(tiny_scene, tmp_path, monkeypatch, sig):
    """Ctrl-C, and SIGTERM (docker stop, Slurm, `timeout`), stop after the step; the resumed run equals a straight one."""
    import os
    import signal

    cfg = tiny(iters=30)
    orig = trainer_mod.Trainer.step

    def step_then_interrupt(self):
        rec = orig(self)
        if self.step_i == 7:
            os.kill(os.getpid(), getattr(signal, sig))  # the handler only sets a flag; the step finishes
        return rec

    monkeypatch.setattr(trainer_mod.Trainer, "step", step_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        fit(tiny_scene, tmp_path / "run", cfg, show_progress=False)
    assert load_checkpoint(checkpoint_path(tmp_path / "run"))["step"] == 7
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "interrupted"
    monkeypatch.setattr(trainer_mod.Trainer, "step", orig)
    assert fit(tiny_scene, tmp_path / "run", None, resume=True, show_progress=False).step == 30
    fit(tiny_scene, tmp_path / "straight", cfg, show_progress=False)
    pa, pb = _params(tmp_path / "run"), _params(tmp_path / "straight")
    assert max(float((pa[k].float() - pb[k].float()).abs().max()) for k in pa if pa[k].numel()) <= 1e-6


def test_resume_refuses_another_scene(tiny_scene, tmp_path):
    import shutil

    cfg = tiny(iters=10)
    fit(tiny_scene, tmp_path / "run", cfg, stop_at=5, show_progress=False)
    other = tmp_path / "other"
    shutil.copytree(tiny_scene, other)
    d = json.loads((other / "scene.json").read_text())
    d["normalization"]["scale"] *= 1.01  # same views, other cameras
    (other / "scene.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match="trained on another scene"):
        fit(other, tmp_path / "run", None, resume=True, show_progress=False)
    (tmp_path / "run" / "config.json").write_text("{broken")
    with pytest.raises(InputError, match="config.json: not valid JSON"):
        fit(tiny_scene, tmp_path / "run", None, resume=True, show_progress=False)


def test_config_errors():
    with pytest.raises(ConfigError, match="unknown preset"):
        resolve_config("nope", "cpu")
    with pytest.raises(ConfigError, match="unknown config key 'loss.nope'"):
        resolve_config("neudonatello", "cpu", None, ["loss.nope=1"])
    with pytest.raises(ConfigError, match="not a valid"):
        resolve_config("neudonatello", "cpu", None, ["train.rays=abc"])
    with pytest.raises(ConfigError, match="uncertainty"):
        resolve_config("baseline", "cpu", None, ["model.scale_conditioning=position+direction+uncertainty"])
    cfg = resolve_config("neudonatello", "cpu", 10, ["loss.nll=0.02", "proposal.samples=32,16", "train.num_step_max=0.05"])
    assert cfg.loss.nll == 0.02 and cfg.proposal.samples == (32, 16) and cfg.train.iters == 10


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "neudon_cli.app", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd)


def test_cli_bad_input_one_line_exit_2(tiny_scene, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "scene.json").write_text("{not json")
    for args, needle in [
        (["fit", bad, "-o", tmp_path / "r0"], "scene.json: not valid JSON"),
        (["fit", tiny_scene, "--preset", "nope", "-o", tmp_path / "r1"], "unknown preset"),
        (["fit", tiny_scene, "--set", "loss.nope=1", "-o", tmp_path / "r2"], "unknown config key"),
    ]:
        p = _cli(*args)
        assert p.returncode == 2, p.stderr
        lines = [x for x in p.stderr.strip().splitlines() if x.strip()]
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in p.stderr, p.stderr


def test_cli_fit_and_resume_other_config(tiny_scene, tmp_path):
    run = tmp_path / "run"
    sets = sum((["--set", s] for s in TINY), [])
    p = _cli("fit", tiny_scene, "-o", run, "--profile", "cpu", "--iters", 6, "--stop-at", 3, *sets)
    assert p.returncode == 0, p.stderr
    p = _cli("fit", tiny_scene, "-o", run, "--profile", "cpu", "--iters", 6, "--resume", *sets, "--set", "loss.nll=0.5")
    assert p.returncode == 2
    lines = [x for x in p.stderr.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "another config" in lines[0] and "loss.nll" in lines[0], p.stderr
    p = _cli("fit", tiny_scene, "-o", run, "--resume", "--set", "loss.nll=0.5")  # on top of the run's config
    assert p.returncode == 2 and "another config" in p.stderr and "loss.nll" in p.stderr, p.stderr
    p = _cli("fit", tiny_scene, "-o", run, "--resume", "--eval", "none", "--set", "train.log_every=2")
    assert p.returncode == 0, p.stderr  # what a run logs and renders may change on resume
    info = json.loads((run / "run.json").read_text())
    assert info["step"] == 6 and info["preset"] == "neudonatello" and info.get("psnr_test") is None
    saved = json.loads((run / "config.json").read_text())
    assert saved["train"]["eval_views"] == 0 and saved["train"]["rays"] == 64  # the run's own config, TINY kept
    p = _cli("fit", tiny_scene, "-o", run, "--profile", "cpu", *sets)
    assert p.returncode == 2 and "already has a checkpoint" in p.stderr


def test_fit_rejects_a_missing_scene(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        fit(tmp_path / "nothing", tmp_path / "run", tiny(iters=2), show_progress=False)


def test_bias_weight_by_kind_and_profile():
    from neudon_core.method import schedules as S
    from neudon_core.method.config import resolve_config

    paper, cpu = resolve_config("neudonatello", "paper"), resolve_config("neudonatello", "cpu")
    end = int(paper.loss.bias_ramp_frac * paper.train.iters)
    assert S.bias_weight(paper, 0, "indoor") == pytest.approx(0.001)
    assert S.bias_weight(paper, end, "indoor") == pytest.approx(0.1)
    assert S.bias_weight(paper, 0, "outdoor") == pytest.approx(0.2)
    # the cpu profile drops it indoors (it dragged the built-in room's surfaces onto the cameras)
    assert S.bias_weight(cpu, 10, "indoor") == 0.0
    assert S.bias_weight(cpu, cpu.train.iters // 10, "object") == pytest.approx(0.1)


def test_bias_near_skip_leaves_out_rays_whose_peak_is_at_the_near_bound(tiny_scene):
    """A skip longer than every ray leaves no ray for the term; none keeps it on every masked ray."""
    logged = {}
    for skip in (0.0, 100.0):
        tr = Trainer(Scene.load(tiny_scene), tiny(iters=10, extra=[f"loss.bias_near_skip={skip}", "train.stage_switch=0.5"]),
                     torch.device("cpu"))
        tr.step_i = 2  # stage 1, the bias term's stage
        logged[skip] = tr.step()
    assert "bias" in logged[0.0] and "bias" not in logged[100.0]
    tr = Trainer(Scene.load(tiny_scene), tiny(iters=10, extra=["loss.bias_textured=true", "train.stage_switch=0.5"]),
                 torch.device("cpu"))
    tr.step_i = 2
    batch = tr.data.sample(64)
    assert "plain" in batch and batch["plain"].dtype == torch.bool  # the pixels the term leaves out
    assert "bias" in tr.step()


def test_curvature_weight_follows_neuralangelo_schedule():
    from neudon_core.method import schedules as S
    from neudon_core.method.config import resolve_config

    cfg = resolve_config("neuralangelo", "cpu")
    w0, it = cfg.loss.curvature, cfg.train.iters
    growth = S.grid_growth(cfg)
    assert growth == pytest.approx((cfg.grid.finest_res / cfg.grid.base_res) ** (1 / (cfg.grid.n_levels - 1)))
    warm_end = int(cfg.schedule.warmup_frac * it)
    assert S.curvature_weight(cfg, 0) == 0.0  # warm-up starts from zero
    start = S.active_levels(cfg, warm_end)
    assert S.curvature_weight(cfg, warm_end) == pytest.approx(w0 / growth ** (start - 1))
    # once every level is active the weight is w0 / growth^(L - 1), and it only falls on the way there
    assert S.active_levels(cfg, it) == cfg.grid.n_levels
    assert S.curvature_weight(cfg, it) == pytest.approx(w0 / growth ** (cfg.grid.n_levels - 1))
    ws = [S.curvature_weight(cfg, s) for s in range(warm_end, it, 50)]
    assert all(b <= a for a, b in zip(ws, ws[1:])) and ws[-1] < ws[0]
    assert S.curvature_weight(resolve_config("neus", "cpu"), it // 2) == 0.0  # no curvature term elsewhere


def test_config_file_reproduces_a_run_and_takes_yaml(tmp_path):
    from neudon_core.method.config import Config, load_config_file

    saved = resolve_config("baseline", "cpu", 123, ["loss.nll=0.02", "proposal.samples=32,16"])
    (tmp_path / "config.json").write_text(json.dumps(saved.to_dict()))
    d = load_config_file(tmp_path / "config.json")
    again = resolve_config(d["preset"], d["profile"], None, [], d)
    assert config_diff(saved, again) == {} and again.preset == "baseline" and again.train.iters == 123
    (tmp_path / "c.yaml").write_text("preset: neus\ntrain.iters: 77\nloss:\n  eikonal: 0.05\n")
    y = load_config_file(tmp_path / "c.yaml")
    c = resolve_config(y["preset"], "cpu", None, ["loss.eikonal=0.07"], y)
    assert c.preset == "neus" and c.train.iters == 77 and c.loss.eikonal == 0.07  # --set wins over the file
    (tmp_path / "bad.yaml").write_text("loss: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config_file(tmp_path / "bad.yaml")
    (tmp_path / "k.json").write_text(json.dumps({"loss": {"nope": 1}}))
    with pytest.raises(ConfigError, match="unknown config key 'loss.nope'"):
        resolve_config("neudonatello", "cpu", None, [], load_config_file(tmp_path / "k.json"), "k.json")
    assert isinstance(Config.from_dict(saved.to_dict()), Config)


def test_mask_rays_draws_that_share_inside_the_masks(tiny_scene):
    from neudon_core.train.data import RaySource

    src = RaySource(Scene.load(tiny_scene), torch.device("cpu"))
    uniform = float(src.sample(4000)["mask"].float().mean())
    inside = float(src.sample(4000, 0.75)["mask"].float().mean())
    assert uniform < 0.7 and inside >= 0.75 + 0.25 * uniform - 0.03


def test_colour_in_the_masks_draws_most_rays_there_by_default(tiny_scene):
    """A masked capture with a varying backdrop (DTU) fits its colour in the masks: by default 3/4 of a batch's
    rays come from inside them; a plain backdrop (colour on every pixel) keeps uniform rays."""
    from neudon_core.train.trainer import Trainer

    shares = {}
    for region in ("mask", "all"):
        tr = Trainer(Scene.load(tiny_scene), tiny(extra=[f"loss.rgb_region={region}"]), torch.device("cpu"))
        batch = tr.data.sample(4000, tr.mask_ray_share())
        shares[region] = float(batch["mask"].float().mean())
    assert shares["mask"] >= 0.75 and shares["all"] < 0.7


def test_a_finished_run_can_be_extended(tiny_scene, tmp_path):
    """fit --resume --iters N on a finished run: it goes on from its step, stage 2 stays stage 2."""
    from neudon_core.method.stages import stage_at
    from neudon_core.train.trainer import extended_config

    run = tmp_path / "run"
    cfg = tiny(iters=8)
    assert fit(tiny_scene, run, cfg, show_progress=False).status == "done"
    ext = extended_config(cfg, 8, 16)
    assert ext.train.iters == 16 and stage_at(ext, 8) == stage_at(cfg, 7) == 2  # the switch keeps its step
    with pytest.raises(ConfigError, match="already at step"):
        extended_config(cfg, 8, 8)
    r = fit(tiny_scene, run, None, resume=True, show_progress=False, extend_to=12)
    assert r.status == "done" and r.step == 12
    assert json.loads((run / "config.json").read_text())["train"]["iters"] == 12
    steps = [json.loads(x)["step"] for x in (run / "log.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 12


def _tb_events(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    return acc


def test_tensorboard_scalars_and_previews_survive_a_resume(tiny_scene, tmp_path):
    cfg = tiny(iters=40, extra=["train.log_every=5", "train.preview_every=20", "train.eval_views=1"])
    run = tmp_path / "run"
    fit(tiny_scene, run, cfg, stop_at=20, show_progress=False)
    at20 = checkpoint_path(run).read_bytes()
    fit(tiny_scene, run, None, resume=True, stop_at=30, show_progress=False)
    checkpoint_path(run).write_bytes(at20)  # as if killed at step 30 with the last checkpoint at step 20
    fit(tiny_scene, run, None, resume=True, show_progress=False)
    acc = _tb_events(run)
    tags = acc.Tags()
    for tag in ("loss/total", "loss/rgb", "loss/eikonal", "train/psnr", "scale/mean", "variance/mean", "lr/fields",
                "eval/psnr_held_out"):
        assert tag in tags["scalars"], (tag, tags["scalars"])
    steps = [e.step for e in acc.Scalars("loss/total")]
    assert steps == list(range(5, 41, 5))  # one value per logged step: steps 25, 30 of the lost session purged
    logged = {json.loads(x)["step"]: json.loads(x)["loss"] for x in (run / "log.jsonl").read_text().splitlines()}
    assert all(abs(e.value - logged[e.step]) < 1e-5 * max(1.0, abs(e.value)) for e in acc.Scalars("loss/total"))
    assert {"preview/rgb", "preview/normal"} <= set(tags["images"])
    fit(tiny_scene, tmp_path / "quiet", tiny(iters=5), show_progress=False, tensorboard=False)
    assert not (tmp_path / "quiet" / "tensorboard").exists()


def test_held_out_views_render_within_eval_max_side(tiny_scene, monkeypatch):
    seen = []
    tr = Trainer(Scene.load(tiny_scene), tiny(extra=["train.eval_max_side=12"]), torch.device("cpu"))
    real = tr.render_image
    monkeypatch.setattr(tr, "render_image", lambda i, width=0, on_chunk=None: (seen.append(width), real(i, width))[1])
    assert tr.evaluate(1) is not None and seen == [12]  # 24 px views at most 12 px on the long side
    tr.cfg.train.eval_max_side = 0
    tr.evaluate(1)
    assert seen[-1] == 0  # 0: the training size


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), None])
def test_grads_finite_sees_one_bad_value_in_a_dense_or_sparse_gradient(bad):
    from neudon_core.train.trainer import _grads_finite

    dense, table, empty = (torch.nn.Parameter(torch.zeros(s)) for s in ((4, 3), (50, 2), (7, 2)))
    opt = torch.optim.SGD([dense, table, empty], lr=0.1)
    for where in ("dense", "sparse"):
        g, vals = torch.ones(4, 3), torch.ones(5, 2)
        if bad is not None:
            (g if where == "dense" else vals)[1, 1] = bad
        dense.grad = g
        table.grad = torch.sparse_coo_tensor(torch.tensor([[3, 8, 9, 20, 41]]), vals, (50, 2))
        empty.grad = torch.sparse_coo_tensor(torch.zeros((1, 0), dtype=torch.long), torch.zeros(0, 2), (7, 2))
        assert _grads_finite(opt) is (bad is None)


def test_generator_states_resume_on_fewer_gpus_and_skip_cuda_on_a_cpu_run(monkeypatch):
    """A resume restores CPU byte tensors, only for the GPUs it has; a CPU run never asks CUDA for its states."""
    from neudon_core import checkpoint as ck_mod

    restored = []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: False)
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", lambda: pytest.fail("CUDA asked on a CPU run"))
    assert set(ck_mod.rng_state()) == {"torch"}
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    monkeypatch.setattr(torch.cuda, "set_rng_state", lambda s, i: restored.append((s.device.type, s.dtype, i)))
    state = torch.get_rng_state()
    ck_mod.set_rng_state({"torch": state, "cuda": [state.clone(), state.clone()]})  # saved on two GPUs
    assert restored == [("cpu", torch.uint8, 0)]


def test_checkpoints_load_onto_the_cpu_whatever_the_device(tiny_scene, tmp_path, monkeypatch):
    """load_state_dict copies onto the parameters' device; mapping the file onto the training device put the
    generator states on the GPU, and every CUDA resume failed there (torch.set_rng_state takes CPU tensors)."""
    import neudon_core.checkpoint as ck_mod

    fit(tiny_scene, tmp_path / "run", tiny(iters=5), stop_at=3, show_progress=False)
    seen = []
    real = torch.load

    def load(*a, **kw):
        seen.append(kw.get("map_location"))
        return real(*a, **kw)

    monkeypatch.setattr(ck_mod.torch, "load", load)
    fit(tiny_scene, tmp_path / "run", tiny(iters=5), resume=True, show_progress=False)
    assert seen == ["cpu"]
    assert load_checkpoint(checkpoint_path(tmp_path / "run"))["step"] == 5
