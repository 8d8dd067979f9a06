"""Profiles and presets as data: each is a mapping of dotted config keys to values plus one line saying what
it is. `method.config.resolve_config` applies profile -> preset (its base first) -> config file -> --set,
all through the one setter, so adding a variant is one `register_preset` call and the CLI's choices and
help come from here. Pure data: `neudon --help` imports it without torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Variant:
    name: str
    description: str
    values: dict[str, Any] = field(default_factory=dict)  # dotted key -> value, applied in order
    base: str | None = None  # a preset applied first (e.g. geo-neus on neus)


PROFILES: dict[str, Variant] = {}
PRESETS: dict[str, Variant] = {}


def register_profile(v: Variant) -> Variant:
    PROFILES[v.name] = v
    return v


def register_preset(v: Variant) -> Variant:
    if v.base is not None and v.base not in PRESETS:
        raise ValueError(f"preset {v.name!r}: unknown base preset {v.base!r}")
    PRESETS[v.name] = v
    return v


def preset_names() -> tuple[str, ...]:
    return tuple(PRESETS)


def profile_names() -> tuple[str, ...]:
    return tuple(PROFILES)


def preset_values(name: str) -> list[tuple[str, Any]]:
    """The (key, value) items of a preset, its base chain first."""
    v = PRESETS[name]
    return (preset_values(v.base) if v.base else []) + list(v.values.items())


def preset_help() -> str:
    return "; ".join(f"{v.name}: {v.description}" for v in PRESETS.values())


# ---- profiles -----------------------------------------------------------------------------------------

register_profile(Variant("paper", "the paper's numbers (a GPU): 300k iterations, 16-level 2^19 grid"))
register_profile(Variant("cpu", "the same method smaller and shorter, for 2 CPU cores (examples/cpu-profile.md)", {
    "grid.n_levels": 8, "grid.n_features": 4, "grid.log2_table": 16, "grid.base_res": 16, "grid.finest_res": 256,
    "grid.impl": "fast",
    "model.geo_hidden": 64, "model.z_dim": 64, "model.unc_hidden": 64, "model.color_hidden": 64,
    "model.color_layers": 2, "model.appearance_dim": 8,
    "model.bg_levels": 6, "model.bg_log2_table": 14, "model.bg_finest": 128, "model.bg_hidden": 32,
    "model.scale_floor": 4e-3,  # half the final-sample spacing near the surface
    "proposal.samples": (64, 32), "proposal.finest": (64, 128), "proposal.n_final": 32, "proposal.log2_table": 14,
    "schedule.lr": 1e-2, "schedule.decay": "exp", "schedule.exp_final": 0.05, "schedule.warmup_frac": 0.02,
    # stage 1 costs ~3x a stage-2 step (per-draw colours) and stage 2's scale waits on its bound: a short
    # stage 1 and a softer stage-2 end buy more held-out PSNR per minute (examples/benchmarks.md)
    "schedule.s_bound_ends": (0.01, 0.016), "train.stage_switch": 0.15,
    "train.iters": 4700, "train.num_step_max": 0.02, "train.num_step_min": 1.0 / (4 * 256), "train.num_taps": 4,
    "train.ckpt_every": 500, "train.preview_every": 700, "train.log_every": 25,
    "train.max_side": 512,  # 2 cores visit each pixel of a 12 MP capture about never (Scene.downscaled)
    "train.chunk": 2048,
    "loss.smooth_points": 1024, "loss.bias_ramp_frac": 0.1,
    "loss.bias_kinds": ("object", "outdoor"),  # indoors the bias term pushed cameras inside the solid
    "train.capacity": "auto",
}))

# A profile's finer tier: what `train.capacity = auto` switches to for an object whose cameras' pixel
# footprint at the region's centre asks for a finest level nearer (in log) twice the profile's than its own
# (train/capacity.py). The cpu tier is the setting that took dtu_scan24 past 26 dB in 18 minutes: the finest
# level doubled, the table 4x, and the samples a finer grid needs spent as twice the stage-2 rays at 3/4 the
# final samples each (examples/benchmarks.md, "DTU past 26 dB").
CAPACITY_TIERS: dict[str, dict[str, Any]] = {
    "cpu": {"grid.finest_res": 512, "grid.log2_table": 18, "train.rays_stage2": 1024, "proposal.n_final": 24},
}


def capacity_keys(profile: str) -> tuple[str, ...]:
    return tuple(CAPACITY_TIERS.get(profile, {}))

# ---- presets ------------------------------------------------------------------------------------------

PRIOR_WEIGHTS = {"depth": 0.1, "normal": 0.05}  # MonoSDF's lambda_2 and lambda_3
MONOSDF_DEPTH_SCALE = 50.0  # MonoSDF's code multiplies the depth targets by 50 (+0.5) before the alignment

_NO_UNCERTAINTY = {"model.uncertainty": False, "loss.adaptive": False, "model.scale_conditioning": "position"}
_SEED = {"model.uncertainty": False, "loss.adaptive": False, "model.scale_conditioning": "global",
         "schedule.s_learned": True, "train.stage_switch": 1.0, "loss.bias": 0.0, "loss.smooth": 0.0,
         "loss.lipschitz": 0.0}  # a single-stage seed system with a learned global scale

register_preset(Variant("neudonatello", "the paper's method"))
register_preset(Variant("ambiguity", "ours: neudonatello + variance where colour is ambiguous, NLL to phi_u, "
                        "image noise", {
    "loss.ambiguity": 0.01,
    "loss.nll_to": "variance",  # the NLL moving the mean field cost icl its completeness (examples/benchmarks.md)
    "loss.nll_noise": 0.02,  # the capture's residual floor, else phi_u runs to the variance cap
}))
register_preset(Variant("baseline", "NeuRodin-like: the uncertainty modules removed", _NO_UNCERTAINTY))
register_preset(Variant("n", "ablation: + NLL", {"loss.adaptive": False, "model.scale_conditioning": "position"}))
register_preset(Variant("na", "ablation: + NLL + adaptive weights", {"model.scale_conditioning": "position"}))
register_preset(Variant("position", "scale from the position only", {"model.scale_conditioning": "position"}))
register_preset(Variant("position+direction", "scale from position and direction",
                        {"model.scale_conditioning": "position+direction"}))
register_preset(Variant("volsdf", "VolSDF: Laplace density, learned global scale",
                        {**_SEED, "render.density_stage1": "volsdf", "train.grad_stage1": "analytic"}))
register_preset(Variant("neus", "NeuS: logistic density, learned global scale",
                        {**_SEED, "render.density_stage1": "neus", "train.grad_stage1": "analytic",
                         "schedule.s_start": 0.05}))  # NeuS's inv_s starts at 20: as a scale, 0.05
register_preset(Variant("neuralangelo", "Neuralangelo: numerical gradients, coarse-to-fine, curvature",
                        {**_SEED, "render.density_stage1": "neus", "train.grad_stage1": "numerical",
                         "train.num_step_mode": "voxel", "schedule.coarse_to_fine": True, "loss.curvature": 5e-4}))
register_preset(Variant("monosdf", "MonoSDF-Grid: uses the scene's depth maps as priors", {
    "model.uncertainty": False, "loss.adaptive": False, "model.scale_conditioning": "global",
    "schedule.s_learned": True, "train.stage_switch": 1.0, "render.density_stage1": "volsdf",
    "train.grad_stage1": "analytic", "loss.bias": 0.0, "loss.lipschitz": 0.0,
    "loss.eikonal": 0.1,  # MonoSDF's lambda_1
    "loss.depth": PRIOR_WEIGHTS["depth"], "loss.depth_align": "image", "loss.depth_target_scale": MONOSDF_DEPTH_SCALE,
    "train.batch_images": 8,  # the per-image scale-and-shift fit needs many rays of few images
}))
register_preset(Variant("monosdf-zero", "ours: monosdf with the depth prior on the SDF's zero crossing, not on the "
                        "rendered (weights' mean) depth", {"loss.depth_at": "crossing"}, base="monosdf"))
register_preset(Variant("geo-neus", "Geo-NeuS: NeuS + SDF at the sparse points + patch NCC", {
    "loss.points": 1.0,  # sdfstudio's multiplier
    "loss.ncc": 0.1,  # ours: 0.5 made the icl fit diverge when the term came on (examples/benchmarks.md)
}, base="neus"))
register_preset(Variant("neuralwarp", "NeuralWarp: VolSDF + patch warping with occlusion masks",
                        {"loss.warp": 0.1}, base="volsdf"))  # ours; NeuralWarp fine-tunes a trained VolSDF
register_preset(Variant("manhattan", "ours, for rooms: baseline + a Manhattan world from the photos' lines (the "
                        "box they outline as the starting shape, plain pixels' normals on its axes)", {
    "loss.manhattan": 0.05, "model.indoor_init": "box",
    "schedule.weight_decay": 0.0,  # decay pulls f toward 0: plain walls and ceilings walk toward the cameras
    "render.indoor_far": "last",  # black at the region's face pulls the walls near it toward the cameras
}, base="baseline"))
