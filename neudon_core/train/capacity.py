"""How much grid a run gets, chosen from the capture: `train.capacity = auto` (the cpu profile) gives an
object the profile's finer tier (presets.CAPACITY_TIERS) when its cameras see clearly finer detail than the
profile's finest cell can hold.

The measure is the finest level at which one cell spans one training pixel at the region's centre: the
grid spans 2 normalised units, a pixel there spans distance / focal, so the level is 2 * focal / distance
(median over the training cameras, at the training image size). dtu_scan24 (~500) and lego (~410) pass the
switch and gained 1.3 and 0.8 dB; fox (~356) and figurine (~343) stay below it, and forced onto the tier one
gained 0.6 dB and the other lost 0.5; on the 160 px synthetic object (~150) the tier made the normals bumpy
(F1@0.01 0.99 -> 0.90): nothing in its photos holds the finer cells still (examples/benchmarks.md, "Capacity
from the cameras"). Rooms get the tier whatever their cameras: they stand inside the region, so a footprint
at its centre says little about the walls, and measured, the tier lowered `baseline`'s Chamfer on both rooms
over three seeds (the realistic room 0.0767 -> 0.0631, icl_livingroom1 0.0355 -> 0.0335) at ~1.4x the step
(examples/benchmarks.md, "The finer tier for rooms").
"""

from __future__ import annotations

import math

import numpy as np

from .. import presets as registry
from ..scene.model import Scene

TIER_AT = math.sqrt(2.0)  # switch where the needed level is nearer (in log) 2x the profile's finest than 1x


def pixel_level(scene: Scene) -> float:
    """The finest level (cells across the [-1, 1] grid) with one cell per pixel at the region's centre."""
    levels = []
    for i in scene.split_indices("train") or range(len(scene.frames)):
        cam = scene.frames[i].camera
        d = float(np.linalg.norm(scene.normalization.to_normalized(cam.center[None])[0]))
        if d > 1e-9:
            levels.append(2.0 * 0.5 * (cam.fx + cam.fy) / d)
    return float(np.median(levels)) if levels else 0.0


def resolve_capacity(cfg, scene: Scene) -> str:
    """Replace `train.capacity = auto` by `fine` (the profile's tier applied) or `fixed` for this scene, at
    its training image size, in place; -> the reason for the run header ("" for `fixed`: the profile's or
    the user's grid; `fine` asked for by name is applied by `resolve_config`)."""
    from ..method.config import _apply_variant

    if cfg.train.capacity != "auto":
        return "the finer tier, as the config says" if cfg.train.capacity == "fine" else ""
    tier = registry.CAPACITY_TIERS.get(cfg.profile, {})
    finest = cfg.grid.finest_res
    cfg.train.capacity = "fixed"
    if not tier:
        return f"the profile's (profile {cfg.profile} has no finer tier)"
    if scene.kind == "indoor":
        why = "a room: its walls stand at every depth from the cameras inside it"
    else:
        level = pixel_level(scene)
        if level < TIER_AT * finest:
            return f"the profile's (one cell per pixel at the centre needs a finest level of {level:.0f}; it has {finest})"
        why = f"one cell per pixel at the centre needs a finest level of {level:.0f}; the profile has {finest}"
    _apply_variant(cfg, list(tier.items()), f"train.capacity tier of profile {cfg.profile}")
    cfg.train.capacity = "fine"
    return f"the finer tier ({why})"


def describe(cfg) -> str:
    g, t = cfg.grid, cfg.train
    return (f"grid finest level {g.finest_res}, table 2^{g.log2_table}; {t.rays_stage2 or t.rays} stage-2 rays x "
            f"{cfg.proposal.n_final} samples")
