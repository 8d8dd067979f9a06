"""Whether a run gets per-image appearance codes, from what the scene records about its lighting.

The paper gives every image a learned appearance code (NeRF-W) for exposure and lighting changes between
photos. A capture under one fixed lighting (DTU's lab) has none to model; the codes then soak up each
image's residual and a held-out view, which has no code of its own, renders with their mean: dtu_scan24
lost 0.76 dB inside the masks with them (examples/benchmarks.md). `prepare` records `appearance` in
scene.json where the reader knows the lighting (or `--appearance` says); `--set model.appearance=` wins.
"""

from __future__ import annotations

from ..scene.model import Scene


def resolve_appearance(cfg, scene: Scene) -> str:
    """Replace `model.appearance = auto` by this scene's choice (in place); -> the reason, "" when the config
    was already resolved (a saved run's, or set by the user)."""
    if cfg.model.appearance != "auto":
        return ""
    if scene.appearance is not None:
        cfg.model.appearance = scene.appearance
        return "recorded in scene.json"
    cfg.model.appearance = "codes"
    return "the paper's; scene.json records no choice"


def describe(cfg) -> str:
    m = cfg.model
    codes = "one for all images" if m.appearance == "none" or m.appearance_dim == 0 else \
        f"a learned code per image ({m.appearance_dim}-d)"
    return codes + (" + a gain and offset per image" if m.exposure else "")
