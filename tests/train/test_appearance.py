"""Per-image appearance codes by what the scene records about its lighting (train/appearance.py)."""

from __future__ import annotations

import json
import shutil

import pytest
import torch

from helpers import TINY, write_dtu_scan
from neudon_core.errors import InputError
from neudon_core.scene import Scene
from neudon_core.train import resolve_config
from neudon_core.train.trainer import Trainer


def _copy_with(tiny_scene, tmp_path, appearance):
    d = json.loads((tiny_scene / "scene.json").read_text())
    d.pop("appearance", None)
    if appearance is not None:
        d["appearance"] = appearance
    out = tmp_path / f"s-{appearance}"
    shutil.copytree(tiny_scene, out)
    (out / "scene.json").write_text(json.dumps(d))
    return out


@pytest.mark.parametrize("recorded,override,codes", [
    (None, [], True),  # nothing recorded: the paper's codes
    ("none", [], False),  # one fixed lighting recorded at prepare
    ("none", ["model.appearance=codes"], True),  # --set wins over scene.json
    ("codes", ["model.appearance=none"], False),
])
def test_the_recorded_appearance_decides_the_codes_and_set_wins(tiny_scene, tmp_path, recorded, override, codes):
    cfg = resolve_config("neudonatello", "cpu", 4, TINY + override)
    tr = Trainer(Scene.load(_copy_with(tiny_scene, tmp_path, recorded)), cfg, torch.device("cpu"))
    assert (tr.fields.color.appearance is not None) == codes
    assert tr.cfg.model.appearance == ("codes" if codes else "none")  # resolved: a saved run keeps its choice
    rgb = tr.fields.color(torch.zeros(5, 3), torch.zeros(5, cfg.model.z_dim), torch.tensor([[0.0, 0.0, 1.0]] * 5),
                          torch.tensor([[0.0, 0.0, 1.0]] * 5), torch.zeros(5, dtype=torch.long))
    assert rgb.shape == (5, 3) and torch.isfinite(rgb).all()


def test_an_unknown_recorded_appearance_is_named(tiny_scene, tmp_path):
    with pytest.raises(InputError, match="unknown appearance 'sometimes'"):
        Scene.load(_copy_with(tiny_scene, tmp_path, "sometimes"))


def test_dtu_records_one_lighting_and_prepare_can_say_otherwise(tmp_path):
    from neudon_core.scene.formats import ReaderOptions, read_scene

    scan = write_dtu_scan(tmp_path / "scan")
    assert read_scene("dtu", scan, tmp_path / "a").appearance == "none"
    assert Scene.load(tmp_path / "a").appearance == "none"
    assert read_scene("dtu", scan, tmp_path / "b", ReaderOptions(appearance="codes")).appearance == "codes"
