"""The CLI shell: subcommands exist with --help, user errors are one line with exit code 2."""

from __future__ import annotations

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
    from neudon_cli.helptext import PRESET_HELP
    from neudon_core.train.config import PRESETS

    named = {p.split(" (")[0].strip() for p in PRESET_HELP.split(", ")}
    assert named == set(PRESETS)


def test_help_keeps_bracketed_defaults():
    r = run_cli("mesh", "--help")
    assert "[default: RUN/mesh.ply]" in " ".join(r.stdout.split()) and "--keep-hidden" in r.stdout


def test_cli_choices_match_the_core_and_are_listed_in_help(tmp_path):
    from typing import get_args

    from neudon_cli import helptext as H
    from neudon_core.scene.model import BACKGROUND_MODELS, KINDS
    from neudon_core.scene.readers import READERS
    from neudon_core.train.config import PROFILES

    assert set(get_args(H.FormatName)) == set(READERS)
    assert get_args(H.KindName) == KINDS and get_args(H.ProfileName) == PROFILES
    assert get_args(H.BgModelName) == BACKGROUND_MODELS
    r = run_cli("prepare", "--help")
    assert "<object|indoor|outdoor>" in r.stdout and "<incremental|global>" in r.stdout
    r = run_cli("prepare", str(tmp_path), "-o", str(tmp_path / "s"), "--kind", "kitchen")
    assert r.returncode == 2 and "kitchen" in r.stderr and "Traceback" not in r.stderr
