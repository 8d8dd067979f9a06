"""The grid a run gets, from its cameras' pixel footprint (train/capacity.py)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from helpers import TINY
from neudon_core.errors import ConfigError
from neudon_core.presets import CAPACITY_TIERS
from neudon_core.scene import Scene
from neudon_core.train import resolve_config
from neudon_core.train.capacity import pixel_level, resolve_capacity
from neudon_core.train.trainer import Trainer

TIER = CAPACITY_TIERS["cpu"]


def _zoomed(scene: Scene, k: float, kind: str | None = None) -> Scene:
    """The same cameras with k times the focal length: k times finer pixels at the region's centre."""
    frames = [dataclasses.replace(f, camera=dataclasses.replace(f.camera, fx=f.camera.fx * k, fy=f.camera.fy * k))
              for f in scene.frames]
    return dataclasses.replace(scene, frames=frames, kind=kind or scene.kind)


def _values(cfg) -> dict:
    return {"grid.finest_res": cfg.grid.finest_res, "grid.log2_table": cfg.grid.log2_table,
            "train.rays_stage2": cfg.train.rays_stage2, "proposal.n_final": cfg.proposal.n_final}


def test_the_pixel_level_scales_with_the_focal_length(tiny_scene):
    s = Scene.load(tiny_scene)
    assert pixel_level(_zoomed(s, 3.0)) == pytest.approx(3.0 * pixel_level(s), rel=1e-6)


def test_an_object_seen_finer_than_the_profile_gets_the_finer_tier_and_a_coarse_one_does_not(tiny_scene):
    s = Scene.load(tiny_scene)
    base = pixel_level(s)
    coarse, fine = resolve_config("neudonatello", "cpu", 4), resolve_config("neudonatello", "cpu", 4)
    profile = _values(coarse)
    assert coarse.train.capacity == "auto"
    assert "profile's" in resolve_capacity(coarse, _zoomed(s, 1.2 * 256 / base))  # below sqrt(2) x 256
    assert coarse.train.capacity == "fixed" and _values(coarse) == profile
    assert "finer tier" in resolve_capacity(fine, _zoomed(s, 1.6 * 256 / base))
    assert fine.train.capacity == "fine" and _values(fine) == TIER
    before = fine.to_dict()
    assert "as the config says" in resolve_capacity(fine, s)  # resolved once: a saved run is not re-chosen
    assert fine.to_dict() == before


def test_rooms_get_the_finer_tier_whatever_their_cameras(tiny_scene):
    s = Scene.load(tiny_scene)
    for k in (0.5, 4.0):  # coarse or fine pixels at the centre: a room's walls are elsewhere
        cfg = resolve_config("neudonatello", "cpu", 4)
        assert "room" in resolve_capacity(cfg, _zoomed(s, k * 256 / pixel_level(s), kind="indoor"))
        assert cfg.train.capacity == "fine" and _values(cfg) == TIER
    cfg = resolve_config("neudonatello", "cpu", 4, ["train.capacity=fixed"])
    assert resolve_capacity(cfg, _zoomed(s, 1.0, kind="indoor")) == "" and cfg.grid.finest_res == 256


def test_a_grid_the_user_sets_is_not_rechosen_and_fine_by_name_keeps_it():
    cfg = resolve_config("neudonatello", "cpu", 4, ["grid.finest_res=384"])
    assert cfg.train.capacity == "fixed" and cfg.grid.finest_res == 384
    cfg = resolve_config("neudonatello", "cpu", 4, ["train.capacity=fine", "grid.finest_res=384"])
    assert cfg.train.capacity == "fine" and cfg.grid.finest_res == 384 and cfg.train.rays_stage2 == TIER["train.rays_stage2"]
    again = resolve_config("neudonatello", "cpu", None, [], cfg.to_dict())  # a saved run's config reloads as it was
    assert again.to_dict() == cfg.to_dict()
    with pytest.raises(ConfigError, match="no finer tier"):
        resolve_config("neudonatello", "paper", 4, ["train.capacity=fine"])


def test_the_trainer_builds_the_chosen_grid(tiny_scene):
    s = _zoomed(Scene.load(tiny_scene), 2 * 256 / pixel_level(Scene.load(tiny_scene)))
    small = [k for k in TINY if k.split("=")[0] not in TIER]  # TINY's own table and samples would fix the grid
    tr = Trainer(s, resolve_config("neudonatello", "cpu", 4, small), torch.device("cpu"))
    assert tr.cfg.train.capacity == "fine" and "finer tier" in tr.capacity_reason
    assert tr.fields.geometry.grid.cfg.finest_res == TIER["grid.finest_res"]
    assert Trainer(s, resolve_config("neudonatello", "cpu", 4, TINY), torch.device("cpu")).cfg.train.capacity == "fixed"
