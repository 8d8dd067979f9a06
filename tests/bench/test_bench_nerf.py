"""`neudon bench nerf`: the density-field reference trains on a scene and scores its held-out views."""

from __future__ import annotations

import json

import torch

from helpers import run_cli


def _fit(scene_dir, iters: int):
    from neudon_core.bench.radiance import fit_reference
    from neudon_core.method.config import resolve_config
    from neudon_core.scene.model import Scene

    cfg = resolve_config("baseline", "cpu", iters, ["train.rays=256", "train.capacity=fixed"])
    torch.manual_seed(0)
    return fit_reference(Scene.load(scene_dir), cfg, torch.device("cpu"))


def test_the_density_field_learns_the_held_out_views(tiny_scene, one_thread):
    before, after = _fit(tiny_scene, 1), _fit(tiny_scene, 200)
    assert len(after.views) == 2 and all(v["name"].endswith(".png") for v in after.views)
    assert after.psnr > before.psnr + 3.0, (before.psnr, after.psnr)
    assert after.psnr_mask is not None  # the tiny object is masked: the score inside the masks is there too
    assert after.pictures[0].shape[1] == 2 * after.size[0]  # photo | render


def test_the_command_writes_its_json_and_picture(tiny_scene, tmp_path, monkeypatch, capsys, one_thread):
    out = tmp_path / "ref"
    code, text = run_cli(["bench", "nerf", tiny_scene, "-o", out, "--iters", "3", "--set", "train.rays=64"],
                         monkeypatch, capsys, stdout=True)
    assert code == 0, text
    info = json.loads((out / "nerf.json").read_text())
    assert info["iters"] == 3 and len(info["views"]) == 2 and info["overrides"] == ["train.rays=64"]
    assert (out / "nerf.png").stat().st_size > 0
    assert "held-out PSNR" in text


def test_pictures_of_views_of_different_sizes_stack():
    import numpy as np

    from neudon_core.bench.radiance import stack_pictures

    pic = stack_pictures([np.full((4, 10, 3), 9, np.uint8), np.full((3, 8, 3), 7, np.uint8)])
    assert pic.shape == (7, 10, 3) and (pic[4:, 8:] == 0).all() and (pic[4:, :8] == 7).all()
