"""The CLI shell: subcommands exist with --help, user errors are one line with exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

COMMANDS = ["prepare", "fit", "mesh", "eval", "demo", "bench"]


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "neudon_cli.app", *args], capture_output=True, text=True, timeout=120)


def test_top_level_help_lists_every_command():
    r = run_cli("--help")
    assert r.returncode == 0, r.stderr
    for c in COMMANDS:
        assert c in r.stdout


@pytest.mark.parametrize("cmd", COMMANDS)
def test_each_command_has_help(cmd):
    r = run_cli(cmd, "--help")
    assert r.returncode == 0, r.stderr
    assert "Usage" in r.stdout


def test_unknown_command_is_a_usage_error():
    r = run_cli("no-such-command")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr


def test_preset_help_names_every_preset():
    from typer.testing import CliRunner

    from neudon_cli.app import app
    from neudon_core.presets import PRESETS

    for cmd in ("fit", "demo"):
        out = CliRunner().invoke(app, [cmd, "--help"], terminal_width=400).output
        assert all(f"{name}:" in out and name in out.split("--preset", 1)[1].split("\n")[0] for name in PRESETS), out


def test_a_preset_is_one_registry_entry(tiny_scene, tmp_path):
    """Register a variant at runtime: the CLI built afterwards lists it, trains it and says so in run.json."""
    from typer.testing import CliRunner

    from helpers import TINY
    from neudon_cli.app import build_app
    from neudon_core import presets

    v = presets.register_preset(presets.Variant("test-smooth", "baseline with a strong smoothness term",
                                                {"loss.smooth": 0.05}, base="baseline"))
    try:
        app = build_app()
        assert "test-smooth: baseline with a strong smoothness term" in CliRunner().invoke(
            app, ["fit", "--help"], terminal_width=400).output
        run = tmp_path / "run"
        sets = sum((["--set", kv] for kv in TINY), [])
        res = CliRunner().invoke(app, ["fit", str(tiny_scene), "-o", str(run), "--preset", v.name, "--profile", "cpu",
                                       "--iters", "6", "--no-tensorboard", *sets])
        assert res.exit_code == 0, res.output
        info = json.loads((run / "run.json").read_text())
        cfg = json.loads((run / "config.json").read_text())
        assert info["preset"] == "test-smooth" and info["step"] == 6
        assert cfg["loss"]["smooth"] == 0.05 and cfg["model"]["uncertainty"] is False  # its own value and its base's
    finally:
        presets.PRESETS.pop(v.name, None)


def test_show_config_is_the_resolved_config(tiny_scene):
    from typer.testing import CliRunner

    from neudon_cli.app import app
    from neudon_core.train import resolve_config

    res = CliRunner().invoke(app, ["fit", str(tiny_scene), "--preset", "geo-neus", "--profile", "cpu",
                                   "--set", "loss.ncc=0.2", "--show-config"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout) == resolve_config("geo-neus", "cpu", None, ["loss.ncc=0.2"]).to_dict()


def test_default_profile_follows_the_device(tiny_scene, monkeypatch):
    """On a GPU machine `fit --device cpu` gets the cpu profile, not the paper's 300k iterations on a CPU."""
    import torch
    from typer.testing import CliRunner

    from neudon_cli.app import app

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    for extra, profile in ((["--device", "cpu"], "cpu"), ([], "paper")):
        res = CliRunner().invoke(app, ["fit", str(tiny_scene), *extra, "--show-config"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["profile"] == profile


def test_help_keeps_bracketed_defaults():
    r = run_cli("mesh", "--help")
    assert "[default: RUN/mesh.ply]" in " ".join(r.stdout.split()) and "--keep-hidden" in r.stdout


def test_cli_choices_match_the_core_and_are_listed_in_help(tmp_path):
    from typing import get_args

    from neudon_cli import helptext as H
    from neudon_core.scene.model import APPEARANCE_MODELS, BACKGROUND_MODELS, KINDS
    from neudon_core.scene.formats import READERS
    from neudon_core.method.config import PROFILES

    assert set(get_args(H.FormatName)) == set(READERS)
    assert get_args(H.KindName) == KINDS and get_args(H.ProfileName) == PROFILES
    assert get_args(H.BgModelName) == BACKGROUND_MODELS and get_args(H.AppearanceName) == APPEARANCE_MODELS
    r = run_cli("prepare", "--help")
    assert "<object|indoor|outdoor>" in r.stdout and "<incremental|global>" in r.stdout
    r = run_cli("prepare", str(tmp_path), "-o", str(tmp_path / "s"), "--kind", "kitchen")
    assert r.returncode == 2 and "kitchen" in r.stderr and "Traceback" not in r.stderr


def test_version_and_eval_choices(tiny_scene, tmp_path):
    from helpers import TINY

    p = subprocess.run([sys.executable, "-m", "neudon_cli.app", "--version"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.startswith("neudon ")
    sets = [a for kv in TINY if not kv.startswith("train.eval_views") for a in ("--set", kv)]
    run = tmp_path / "every"
    p = subprocess.run([sys.executable, "-m", "neudon_cli.app", "fit", str(tiny_scene), "-o", str(run), "--profile",
                        "cpu", "--iters", "20", "--eval", "every:10", *sets, "--set", "train.eval_views=1"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    recs = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs if "psnr_test" in r] == [10]  # step 20 is the end: rendered once, in run.json
    assert json.loads((run / "run.json").read_text())["psnr_test"] is not None
    assert "held-out PSNR" in p.stdout  # the result table goes to stdout, progress to stderr
    p = subprocess.run([sys.executable, "-m", "neudon_cli.app", "fit", str(tiny_scene), "-o", str(tmp_path / "none"),
                        "--profile", "cpu", "--iters", "5", "--eval", "none", *sets],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and json.loads((tmp_path / "none" / "run.json").read_text()).get("psnr_test") is None
    p = subprocess.run([sys.executable, "-m", "neudon_cli.app", "fit", str(tiny_scene), "-o", str(tmp_path / "bad"),
                        "--eval", "sometimes"], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "--eval" in lines[0], p.stderr


def test_every_option_shows_its_default_and_choices():
    """Walk the whole app: each option that takes a value says its default (or is required), and an option with
    fixed choices lists them."""
    from typing import Literal, get_args, get_origin

    import typer
    from typer.core import TyperOption

    from neudon_cli.app import app

    def walk(c, path):
        if hasattr(c, "commands"):
            for name, sub in c.commands.items():
                yield from walk(sub, [*path, name])
        else:
            yield path, c

    missing, no_choices = [], []
    for path, c in walk(typer.main.get_command(app), []):
        ctx = c.make_context(" ".join(path) or "neudon", ["--help"], resilient_parsing=True)
        for p in c.params:
            if not isinstance(p, TyperOption) or p.name == "help" or p.hidden:
                continue
            opts, text = p.get_help_record(ctx)
            single_flag = p.is_flag and not p.secondary_opts
            if not single_flag and not p.required and "[default:" not in text:
                missing.append(f"{' '.join(path)} {opts}")
            ann = p.type_descriptor.annotation
            if get_origin(ann) is not Literal:  # Optional[Literal[...]]
                ann = next((a for a in get_args(ann) if get_origin(a) is Literal), ann)
            choices = get_args(ann) if get_origin(ann) is Literal else getattr(p.type_descriptor.annotation, "__members__", None)
            if choices and not all(str(ch) in opts for ch in choices):
                no_choices.append(f"{' '.join(path)} {opts}")
    assert not missing, missing
    assert not no_choices, no_choices


@pytest.mark.parametrize("exc", ["cuda", "host"])
def test_out_of_memory_is_one_line(tmp_path, monkeypatch, capsys, exc):
    """A CUDA OOM (torch.cuda.OutOfMemoryError, a RuntimeError) or a host MemoryError: one line, exit 2."""
    import torch

    import neudon_core.mesh.runs as mesh_runs
    from neudon_cli.app import main

    def boom(*a, **k):
        raise (torch.cuda.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB") if exc == "cuda"
               else MemoryError())

    monkeypatch.setattr(mesh_runs, "mesh_run", boom)
    monkeypatch.setattr(sys, "argv", ["neudon", "mesh", str(tmp_path), "-o", str(tmp_path / "m.ply")])
    with pytest.raises(SystemExit) as e:
        main()
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert e.value.code == 2 and len(lines) == 1 and "out of" in lines[0] and "Traceback" not in err, err
