"""Training configuration: the dataclasses (METHOD.md, one value each), the one setter, and resolving
profile -> preset -> config file -> --set into a validated Config. The profiles and presets themselves are
data in `neudon_core.presets`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import presets as registry
from ..errors import ConfigError, InputError
from ..jsonfile import read_json
from ..fields.grid_spec import HashGridConfig as GridConfig  # one grid config: the run's `grid` section
from ..presets import MONOSDF_DEPTH_SCALE, PRIOR_WEIGHTS, preset_names, profile_names

PROFILES = profile_names()  # the built-in ones; registry.PROFILES / PRESETS hold what is registered now
PRESETS = preset_names()

BACKGROUNDS = ("auto", "none", "constant", "nerf++")
APPEARANCES = ("auto", "codes", "none")  # auto: as scene.json records (train.appearance), else codes
# keys older runs' config.json may hold; they no longer do anything (read, then dropped)
RETIRED_KEYS = ("schedule.s_end", "schedule.s_anneal_frac")
PRIORS = ("depth", "normal")  # what `fit --priors` can read from a scene (loss.depth / loss.normal)


@dataclass
class ModelConfig:
    geo_hidden: int = 256
    z_dim: int = 256
    sphere_radius: float = 0.5  # geometric init of objects (and the smallest inside-out radius indoors)
    indoor_radius: float = 0.0  # inside-out init sphere of indoor scenes; 0: enclose every camera (see FieldSet)
    indoor_init: str = "sphere"  # sphere | box: the box the photos' 3D lines outline (train/room_init.py; ours)
    uncertainty: bool = True  # phi_u + Monte Carlo propagation (off in `baseline`)
    unc_hidden: int = 256
    unc_layers: int = 2
    var_floor: float = 1e-6
    var_init: float = 1e-4
    unc_features: str = "frozen"  # frozen: phi_u reads a copy of the grid taken at the stage switch | live
    var_bound: float = 3.0  # beta_f <= var_bound x the current scale cap (fields.fieldset.variance_cap); 0: off
    color_hidden: int = 256
    color_layers: int = 4
    appearance: str = "auto"  # codes (per image, the paper) | none | auto: as scene.json records, else codes
    appearance_dim: int = 32
    exposure: bool = False  # ours: a gain and an offset per image and channel on the colour (fields/color.py)
    dir_freq: int = 4
    scale_conditioning: str = "position+direction+uncertainty"
    scale_floor: float = 1e-4
    bg_levels: int = 8
    bg_log2_table: int = 17
    bg_finest: int = 512
    bg_hidden: int = 64
    bg_view_dependent: bool = True  # False: the NeRF++ background's colour ignores the view direction


@dataclass
class ProposalConfig:
    enabled: bool = True
    samples: tuple = (256, 96)  # proposal samples per level, coarse to fine
    finest: tuple = (64, 256)
    n_levels: int = 5
    log2_table: int = 17
    hidden: int = 16
    n_final: int = 48
    interlevel_weight: float = 1.0
    lr: float = 1e-3


@dataclass
class RenderConfig:
    n_mc: int = 10
    mc_colors: str = "per_draw"  # per_draw: c_n from the n-th draw's normal (paper) | mean: one colour for all draws
    density_stage1: str = "volsdf"  # volsdf | tuvr | neus
    density_stage2: str = "tuvr"
    fprime_min: float = 0.1  # |f'| clamp from below in TUVR
    n_bg: int = 32  # background samples (outdoor), linear in disparity
    background: str = "auto"  # auto | none | constant | nerf++; auto: by what the scene has (train.backgrounds)
    indoor_far: str = "black"  # black | last: indoors without a background, the colour of what a ray has left at
    # the region's face (last: its last sample's colour, a closed room; ours, preset `manhattan`)
    bg_init: tuple = ()  # `constant`: the starting RGB; empty: the images' median border colour
    white_bg: bool = False  # masked object scenes: the colour behind the object (else estimated from images)


@dataclass
class LossConfig:
    rgb: float = 1.0
    nll: float = 0.01
    nll_gamma: float = 0.5
    nll_eps: float = 1e-3
    nll_to: str = "all"  # all: the NLL reaches the mean SDF, the scale and the colours too (the paper, sec. 3.2)
    # | variance (ours): only phi_u, so beta_C's dependence on the geometry is not a gradient on the geometry
    nll_noise: float = 0.0  # ours: > 0 learns a colour noise sigma per image (starting here) added to beta_C^2
    ambiguity: float = 0.0  # our extension (preset `ambiguity`): variance from the colour's sensitivity to the SDF
    ambiguity_floor: float = 0.01  # colour residual floor of that target (about the sensor noise)
    eikonal: float = 0.01
    bias: float = -1.0  # -1: by scene kind (outdoor 0.2; indoor and objects ramp 0.001 -> 0.1)
    bias_ramp: tuple = (0.001, 0.1)
    bias_ramp_frac: float = 10_000 / 300_000
    bias_kinds: tuple = ("object", "indoor", "outdoor")  # scene kinds that use it (the cpu profile drops indoor)
    bias_eps: float = 5e-4
    bias_near_skip: float = 0.0  # ours: rays whose t* lies within this distance of their near bound get no bias term
    bias_textured: bool = False  # ours: only rays of textured pixels (train/manhattan.plain_pixels) get the bias term
    bias_t: str = "argmax"  # the ray's surface point t* of the bias loss: argmax of the weights (NeuRodin) | median
    smooth: float = 0.005
    smooth_eps: float = 0.01
    smooth_form: str = "paper"  # paper: eq. 11 (n.n' - 1)^2 | l2 (ours): |n - n'|^2, second order in the angle
    manhattan: float = 0.0  # ours: rendered normals of plain pixels -> the nearest of three room axes (train/manhattan.py)
    manhattan_from: float = 0.1  # ... from this share of the run on (the surfaces must first find their edges)
    manhattan_form: str = "cos"  # cos: 1 - |n.a| | angle: |n - a| (linear in the angle: flatter, but worse F1 on the room)
    manhattan_axes: str = "lines"  # lines: fixed, from the photos' straight lines (scene/vanishing.py; falls back to
    # normals when they do not fix a frame) | normals: from the cameras' up, refined from the rendered normals
    smooth_stage1: float = 0.0  # ours: smoothness already in stage 1 (the paper: stage 2 only, `smooth`)
    smooth_points: int = 4096
    lipschitz: float = 1e-5
    curvature: float = 0.0  # Neuralangelo
    depth: float = 0.0  # depth prior weight (fit --priors depth; MonoSDF 0.1): the scene's depth maps
    depth_align: str = "image"  # image: scale-and-shift-invariant per image (MonoSDF) | none: metric depth
    depth_target_scale: float = 1.0  # MonoSDF's code: targets x 50 + 0.5 before the fit (sets the strength;
    # fit --priors depth and preset monosdf use 50)
    depth_at: str = "mean"  # mean: the rendered (expected) depth, as MonoSDF | crossing: the SDF's zero crossing
    normal: float = 0.0  # normal prior weight (fit --priors normal; MonoSDF 0.05): the depth maps' local planes
    points: float = 0.0  # Geo-NeuS: mean |f| at the scene's sparse SfM points (train.multiview)
    points_batch: int = 1024
    points_from: str = "scene"  # scene: its SfM points (or SIFT triangulated from the poses) | lines (ours,
    # experimental): points on the photos' 3D lines along the Manhattan axes (scene/line_points.py: wall junctions of
    # a plain room; on a textured capture most are ghosts, see examples/benchmarks.md)
    ncc: float = 0.0  # Geo-NeuS: 1 - NCC of plane-warped patches at the zero crossing, best source views
    warp: float = 0.0  # NeuralWarp: the same on the heaviest samples of each ray, weighted, occlusion-masked
    warp_samples: int = 4
    mv_patch: int = 11  # patch side in pixels (both papers: 11)
    mv_views: int = 4  # source views per reference view (nearest, optical axes within 60 degrees)
    mv_best: int = 2  # Geo-NeuS: mean over the best this many source views
    mv_rays: int = 128  # rays of each batch that carry the photo-consistency terms
    mv_start: float = 0.2  # fraction of the run before they start (warping through a blob says nothing)
    mask: float = 0.1  # silhouette loss weight where masks are present
    bg_distortion: float = 0.0  # Mip-NeRF 360's distortion loss on the NeRF++ background's weights (0.01 there)
    backdrop: float = 0.1  # ours: objects without masks on a plain backdrop: opacity -> 0 where the backdrop shows
    rgb_region: str = "auto"  # all | mask (colour losses inside the masks only, NeuS) | auto: mask unless the
    # masked-out pixels show one colour (then that colour is a target too, as on the demo's white backdrop)
    mask_kind: str = "opacity"  # opacity (NeuS) | sdf: zero level vs mask (IDR; worse on the demo)
    adaptive: bool = True  # uncertainty-adaptive weights on eikonal and smoothness (stage 2)
    adaptive_stage1: bool = False
    mu: float = 0.8
    eta: float = 1.0
    k: float = 10.0
    tau: float = 0.5


@dataclass
class ScheduleConfig:
    lr: float = 1e-3
    weight_decay: float = 0.01
    betas: tuple = (0.9, 0.99)
    decay: str = "steps"  # steps (paper) | exp
    decay_at: tuple = (160_000 / 300_000, 240_000 / 300_000)
    decay_factor: float = 0.1
    exp_final: float = 0.05  # lr multiplier at the end of the run for decay="exp"
    warmup_frac: float = 500 / 300_000
    bg_lr: tuple = (1e-2, 1e-4)
    prop_decay_at: tuple = (0.5, 0.75, 0.9)
    prop_decay_factor: float = 1.0 / 3.0
    s_start: float = 0.1  # s_u's initial value (and a learned global scale's)
    s_bound_ends: tuple = (0.01, 3e-4)  # the scale bound's end value in stage 1 and stage 2 (schedules.s_bound)
    s_bound_mid: float = 10.0  # the bound at the middle of each stage, as a multiple of that stage's end (> 1)
    s_learned: bool = False  # VolSDF / NeuS: one learnable global scale instead of the schedule
    coarse_to_fine: bool = False  # Neuralangelo level activation
    c2f_levels_start: int = 4
    c2f_frac: float = 0.5


@dataclass
class TrainConfig:
    iters: int = 300_000
    rays: int = 512
    rays_stage2: int = 0  # 0: same as `rays` (Tanks and Temples profile uses 8192)
    capacity: str = "fixed"  # fixed (as configured) | auto (the profile's finer tier where the cameras' pixel
    # footprint asks for it, train/capacity.py) | fine (that tier whatever the cameras); a run records fixed or fine
    stage_switch: float = 0.5  # fraction of the run; >= 1 means single stage
    grad_stage1: str = "numerical"  # numerical | analytic
    grad_stage2: str = "analytic"
    num_step_max: float = 0.1
    num_step_min: float = 1.0 / (4 * 2048)
    num_step_mode: str = "stochastic"  # stochastic (NeuRodin) | voxel (Neuralangelo: finest active level)
    num_taps: int = 6  # numerical-gradient stencil: 6 central differences (paper) or 4 (tetrahedron)
    seed: int = 0
    ckpt_every: int = 1000
    preview_every: int = 2000
    log_every: int = 50
    preview_width: int = 128
    eval_views: int = 3  # held-out views rendered for the final PSNR (0 = skip)
    eval_width: int = 0  # > 0: render held-out views at this width; 0: at most eval_max_side on the long side
    eval_max_side: int = 1024  # the held-out views' long side when eval_width is 0 (0: the training size)
    eval_every: int = 0  # > 0: also render the held-out views every this many steps (log.jsonl, TensorBoard)
    nan_patience: int = 5
    downscale: int = 0  # train (and evaluate) on images shrunk by this factor; 0: the smallest keeping max_side
    max_side: int = 0  # with downscale 0: longest image side in pixels (0 = full size)
    chunk: int = 1024  # rays per chunk when rendering whole images
    mask_rays: float = 0.75  # where colour losses keep to the masks (a backdrop that varies): share of rays drawn
    # inside them; the rest uniform, so the mask loss still sees the background (dtu_scan24, examples/benchmarks.md)
    batch_images: int = 0  # rays of a batch from this many images (0: uniform over all pixels); a per-image
    # scale-and-shift depth fit needs many rays of one image (MonoSDF draws each batch from one image)


@dataclass
class Config:
    preset: str = "neudonatello"
    profile: str = "paper"
    grid: GridConfig = field(default_factory=GridConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    proposal: ProposalConfig = field(default_factory=ProposalConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Config":
        cfg = Config()
        for key, value in _flatten(d).items():
            if key in RETIRED_KEYS:
                continue
            _set(cfg, key, value, source="config.json")
        return cfg

    @staticmethod
    def load(path: str | Path) -> "Config":
        """A run's config.json; a hand-edited one that no longer parses is one line naming the file."""
        d = read_json(path, "run config")
        try:
            return Config.from_dict(d)
        except (ValueError, TypeError, KeyError, AttributeError) as e:
            raise InputError(f"{path}: not a run config ({type(e).__name__}: {str(e)[:100]})") from None


# ---- profiles and presets ------------------------------------------------------------------------

def _apply_variant(cfg: Config, items: list[tuple[str, Any]], source: str) -> None:
    for key, value in items:
        _set(cfg, key, value, source=source)


def prior_overrides(text: str) -> list[str]:
    """`fit --priors depth[,normal]` -> the --set items that switch those losses on (MonoSDF's weights)."""
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    bad = [n for n in names if n not in PRIORS]
    if not names or bad:
        raise ConfigError(f"--priors {text!r}: expected a comma-separated list of {', '.join(PRIORS)}")
    out = [f"loss.{n}={PRIOR_WEIGHTS[n]}" for n in names]
    if "depth" in names:
        out += ["train.batch_images=8", f"loss.depth_target_scale={MONOSDF_DEPTH_SCALE}"]  # the per-image scale-and-shift fit needs rays of few images
    return out


def eval_overrides(text: str) -> list[str]:
    """`fit --eval none|end|every:N` -> --set items (train.eval_views / train.eval_every)."""
    t = str(text).strip().lower().replace(" ", ":")
    if t == "end":
        return []
    if t == "none":
        return ["train.eval_views=0"]
    if t.startswith("every:") and t[6:].isdigit() and int(t[6:]) > 0:
        return [f"train.eval_every={int(t[6:])}"]
    raise ConfigError(f"--eval {text!r}: expected none, end or every:N (N > 0 steps)")


def used_priors(cfg: "Config") -> tuple[str, ...]:
    """The priors a run uses (said in its header, run.json and every bench table)."""
    return tuple(n for n in PRIORS if getattr(cfg.loss, n) > 0)


def default_profile(device: str | None = None) -> str:
    """paper where the run goes to CUDA (`--device`, or auto with a GPU), else cpu."""
    from ..device import pick_device

    return "paper" if pick_device(device).type == "cuda" else "cpu"


def load_config_file(path: str | Path) -> dict[str, Any]:
    """A config file for `fit --config`: JSON (a run's config.json) or YAML, nested or dotted keys."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the config file ({e})") from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            d = yaml.safe_load(text)
        else:
            d = json.loads(text)
    except Exception as e:  # json / yaml parse errors
        raise ConfigError(f"{path}: not valid {'YAML' if path.suffix.lower() in ('.yaml', '.yml') else 'JSON'} "
                          f"({str(e).splitlines()[0][:100] if str(e) else type(e).__name__})") from None
    if not isinstance(d, dict):
        raise ConfigError(f"{path}: a config file must hold a mapping of keys to values")
    return d


def resolve_config(preset: str = "neudonatello", profile: str | None = None, iters: int | None = None,
                   overrides: list[str] | None = None, file_values: dict[str, Any] | None = None,
                   file_name: str = "--config") -> Config:
    """Preset + profile + a config file's values + --iters + `--set key=value` overrides -> a validated Config."""
    profile = profile or default_profile()
    if profile not in registry.PROFILES:
        raise ConfigError(f"unknown profile {profile!r} (expected one of {', '.join(registry.PROFILES)})")
    if preset not in registry.PRESETS:
        raise ConfigError(f"unknown preset {preset!r} (expected one of {', '.join(registry.PRESETS)})")
    cfg = Config(preset=preset, profile=profile)
    _apply_variant(cfg, list(registry.PROFILES[profile].values.items()), f"profile {profile}")
    _apply_variant(cfg, registry.preset_values(preset), f"preset {preset}")
    preset_made = _flatten(cfg.to_dict())
    for key, value in _flatten(dict(file_values or {})).items():
        if key in ("preset", "profile") or key in RETIRED_KEYS:
            continue
        _set(cfg, key, value, source=file_name)
    if iters is not None:
        if iters <= 0:
            raise ConfigError(f"--iters must be positive, got {iters}")
        cfg.train.iters = int(iters)
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value (e.g. loss.nll=0.02)")
        key, value = item.split("=", 1)
        _set(cfg, key.strip(), value.strip(), source="--set")
    now = _flatten(cfg.to_dict())
    explicit = {k for k in registry.capacity_keys(profile) if now[k] != preset_made[k]}  # a config dump reloads as auto
    if cfg.train.capacity == "auto" and explicit:
        cfg.train.capacity = "fixed"  # a grid or ray count the user chose is not re-chosen from the cameras
    if cfg.train.capacity == "fine":  # the tier asked for by name: the keys the user set themselves stay
        _apply_variant(cfg, [(k, v) for k, v in registry.CAPACITY_TIERS.get(profile, {}).items() if k not in explicit],
                       f"train.capacity tier of profile {profile}")
    validate_config(cfg)
    return cfg


def validate_config(cfg: Config) -> None:
    from ..fields.scale import CONDITIONINGS

    for key, v in _flatten(cfg.to_dict()).items():  # a NaN learning rate would surface as NaNs in training
        if any(isinstance(x, float) and not math.isfinite(x) for x in (v if isinstance(v, (list, tuple)) else [v])):
            raise ConfigError(f"{key} must be a finite number, got {v}")

    if cfg.model.scale_conditioning not in CONDITIONINGS:
        raise ConfigError(f"model.scale_conditioning must be one of {', '.join(CONDITIONINGS)}")
    if cfg.model.scale_conditioning == "position+direction+uncertainty" and not cfg.model.uncertainty:
        raise ConfigError("model.scale_conditioning uses the uncertainty but model.uncertainty is off")
    for k in ("density_stage1", "density_stage2"):
        if getattr(cfg.render, k) not in ("volsdf", "tuvr", "neus"):
            raise ConfigError(f"render.{k} must be volsdf, tuvr or neus")
    from ..scene.model import KINDS

    if any(k not in KINDS for k in cfg.loss.bias_kinds):
        raise ConfigError(f"loss.bias_kinds must name scene kinds ({', '.join(KINDS)})")
    if cfg.loss.bias_t not in ("argmax", "median"):
        raise ConfigError("loss.bias_t must be argmax or median")
    if cfg.loss.nll_noise < 0:
        raise ConfigError("loss.nll_noise must be >= 0 (0: none, the paper; > 0: the starting noise sigma)")
    if cfg.loss.nll_to not in ("all", "variance"):
        raise ConfigError("loss.nll_to must be all (the paper) or variance (phi_u only)")
    if cfg.render.mc_colors not in ("per_draw", "mean"):
        raise ConfigError("render.mc_colors must be per_draw or mean")
    if cfg.model.unc_features not in ("frozen", "live"):
        raise ConfigError("model.unc_features must be frozen or live")
    if cfg.train.capacity not in ("fixed", "auto", "fine"):
        raise ConfigError("train.capacity must be fixed, auto (from the cameras' pixel footprint) or fine")
    if cfg.train.capacity == "fine" and not registry.capacity_keys(cfg.profile):
        raise ConfigError(f"train.capacity=fine: profile {cfg.profile} has no finer tier (only "
                          f"{', '.join(p for p in registry.PROFILES if registry.capacity_keys(p))} do)")
    if cfg.render.background not in BACKGROUNDS:
        raise ConfigError(f"render.background must be one of {', '.join(BACKGROUNDS)}")
    if len(cfg.render.bg_init) not in (0, 3):
        raise ConfigError("render.bg_init must be three numbers (an RGB colour in [0, 1])")
    if cfg.loss.rgb_region not in ("auto", "all", "mask"):
        raise ConfigError("loss.rgb_region must be auto, all or mask")
    if cfg.loss.mask_kind not in ("sdf", "opacity"):
        raise ConfigError("loss.mask_kind must be sdf or opacity")
    if cfg.loss.smooth_form not in ("paper", "l2"):
        raise ConfigError("loss.smooth_form must be paper (eq. 11) or l2")
    if cfg.loss.points_from not in ("scene", "lines"):
        raise ConfigError("loss.points_from must be scene (its sparse points) or lines (points on the photos' 3D lines)")
    if cfg.loss.manhattan_form not in ("angle", "cos"):
        raise ConfigError("loss.manhattan_form must be angle (|n - a|) or cos (1 - |n . a|)")
    if cfg.model.appearance not in APPEARANCES:
        raise ConfigError("model.appearance must be auto (as the scene records), codes (per image) or none")
    if cfg.render.indoor_far not in ("black", "last"):
        raise ConfigError("render.indoor_far must be black or last (the last sample's colour: a closed room)")
    if cfg.model.indoor_init not in ("sphere", "box"):
        raise ConfigError("model.indoor_init must be sphere or box (the box the photos' 3D lines outline)")
    if cfg.loss.manhattan_axes not in ("lines", "normals"):
        raise ConfigError("loss.manhattan_axes must be lines (from the photos' straight lines) or normals")
    if cfg.loss.depth_at not in ("mean", "crossing"):
        raise ConfigError("loss.depth_at must be mean (the rendered depth) or crossing (the SDF's zero crossing)")
    if cfg.loss.depth_align not in ("image", "none"):
        raise ConfigError("loss.depth_align must be image (scale-and-shift per image) or none (metric depth)")
    if cfg.loss.depth < 0 or cfg.loss.normal < 0 or cfg.train.batch_images < 0 or cfg.loss.depth_target_scale <= 0:
        raise ConfigError("loss.depth, loss.normal and train.batch_images must not be negative, "
                          "loss.depth_target_scale must be positive")
    for k in ("grad_stage1", "grad_stage2"):
        if getattr(cfg.train, k) not in ("numerical", "analytic"):
            raise ConfigError(f"train.{k} must be numerical or analytic")
    if cfg.render.n_mc < 2 and cfg.model.uncertainty:
        raise ConfigError("render.n_mc must be at least 2 (the sample variance needs two draws)")
    if len(cfg.schedule.s_bound_ends) not in (1, 2) or min(cfg.schedule.s_bound_ends, default=0) <= 0:
        raise ConfigError("schedule.s_bound_ends must be one or two positive numbers (stage 1, stage 2)")
    if not cfg.schedule.s_bound_mid > 1.0:
        raise ConfigError("schedule.s_bound_mid must be > 1 (the scale bound at the middle of a stage, in ends)")
    if cfg.train.rays <= 0 or cfg.train.iters <= 0:
        raise ConfigError("train.rays and train.iters must be positive")
    for k in ("ckpt_every", "log_every"):
        if getattr(cfg.train, k) <= 0:
            raise ConfigError(f"train.{k} must be a positive number of steps")
    if cfg.train.preview_every < 0 or cfg.train.eval_views < 0 or cfg.train.eval_every < 0:
        raise ConfigError("train.preview_every, train.eval_views and train.eval_every must be >= 0 (0: none)")
    if not 0.0 <= cfg.train.mask_rays <= 1.0:
        raise ConfigError("train.mask_rays must be in [0, 1] (share of rays drawn inside the masks)")
    if cfg.train.eval_width < 0 or cfg.train.eval_max_side < 0:
        raise ConfigError("train.eval_width and train.eval_max_side must be >= 0 (0: automatic / full size)")
    if cfg.train.downscale < 0 or cfg.train.max_side < 0:
        raise ConfigError("train.downscale and train.max_side must be >= 0 (0: automatic / full size)")
    if cfg.train.num_taps not in (4, 6):
        raise ConfigError("train.num_taps must be 4 (tetrahedron) or 6 (central differences)")
    if len(cfg.proposal.samples) != len(cfg.proposal.finest):
        raise ConfigError("proposal.samples and proposal.finest need one entry per proposal level")


# ---- key=value plumbing -----------------------------------------------------------------------------

def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _keys(obj: Any, prefix: str = "") -> list[str]:
    out = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out += _keys(v, f"{prefix}{f.name}.") if dataclasses.is_dataclass(v) else [f"{prefix}{f.name}"]
    return out


def _set(cfg: Config, key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    obj: Any = cfg
    for p in parts[:-1]:
        if not dataclasses.is_dataclass(obj) or not hasattr(obj, p):
            raise ConfigError(f"{source}: unknown config key {key!r} (known: {', '.join(_keys(cfg))})")
        obj = getattr(obj, p)
    name = parts[-1]
    fields = {f.name: f for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj) else {}
    if name not in fields or dataclasses.is_dataclass(getattr(obj, name)):
        raise ConfigError(f"{source}: unknown config key {key!r} (known: {', '.join(_keys(cfg))})")
    current = getattr(obj, name)
    try:
        setattr(obj, name, _coerce(value, current))
    except (ValueError, TypeError):
        raise ConfigError(f"{source}: {key}={value!r} is not a valid {type(current).__name__}") from None


def _coerce(value: Any, current: Any) -> Any:
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
        s = str(value).lower()
        if s in ("1", "true", "yes", "on"):
            return True
        if s in ("0", "false", "no", "off"):
            return False
        raise ValueError(value)
    if isinstance(current, int):
        if isinstance(value, float) and not value.is_integer():
            raise ValueError(value)
        return int(float(value)) if isinstance(value, str) and ("e" in value.lower() or "." in value) else int(value)
    if isinstance(current, float):
        return float(value)
    if isinstance(current, tuple):
        if isinstance(value, (list, tuple)):
            seq = list(value)
        else:
            seq = [v for v in str(value).strip("()[] ").split(",") if v.strip()]
        typ = type(current[0]) if current else float
        return tuple(typ(float(v)) if typ is int else typ(v) for v in seq)
    if isinstance(current, str):
        return str(value)
    return value


# Keys whose default changed after runs without them were cached: what those runs had in effect (bench caches
# compare a missing key with this, not with today's default).
LEGACY_DEFAULTS: dict[str, Any] = {"loss.backdrop": 0.0}

# What a resumed run may change: how often it logs, previews, checkpoints and renders its held-out views.
# None of them touches the trained state (the held-out renders keep the RNG state), so a resume with another
# value still equals a straight run.
RESUME_FREE = ("train.eval_views", "train.eval_width", "train.eval_max_side", "train.eval_every",
               "train.preview_every", "train.ckpt_every", "train.log_every")


def config_diff(a: Config, b: Config) -> dict[str, tuple[Any, Any]]:
    """{key: (a value, b value)} for every leaf that differs (preset/profile names excluded)."""
    fa, fb = _flatten(a.to_dict()), _flatten(b.to_dict())
    return {k: (fa[k], fb.get(k)) for k in fa if k not in ("preset", "profile") and fa[k] != fb.get(k)}

