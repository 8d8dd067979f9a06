"""All trainable fields of one run, built from the config (so a checkpoint rebuilds exactly)."""

from __future__ import annotations

import torch
from torch import nn

from .background import BackgroundField, ConstantBackground
from .color import ColorNet
from .geometry import GeometryNet
from .encoding import HashGridConfig
from .grids import make_grid
from .noise import ImageNoise
from .proposal import ProposalField
from .scale import ScaleNet
from .uncertainty import UncertaintyNet


INDOOR_CAMERA_MARGIN = 1.25


def init_radius(m, camera_centers) -> float:
    """Radius of the inside-out init sphere: every camera must start in free space.

    Why: a camera that starts inside the solid side renders every ray opaque at its first sample, and the
    colour network can paint the image right there, so nothing pushes the surface away again
    (examples/design-notes.md). The 25 % margin keeps them well clear of the init surface (the inside-out
    init is within ~2 % of a sphere, see GeometryNet._geometric_init).
    """
    if m.indoor_radius > 0:
        return float(m.indoor_radius)
    if camera_centers is None or len(camera_centers) == 0:
        return float(m.sphere_radius)
    far = float(torch.as_tensor(camera_centers, dtype=torch.float64).norm(dim=-1).max())
    return max(float(m.sphere_radius), INDOOR_CAMERA_MARGIN * far)


class FieldSet(nn.Module):
    def __init__(self, cfg, n_images: int, scene_kind: str, camera_centers=None, final_var_cap: float = 0.0):
        """`final_var_cap`: the bound on beta_f^2 at the end of the run (method.schedules.var_cap), used where no
        step's cap is given (meshes); 0 = unbounded."""
        super().__init__()
        g, m, p = cfg.grid, cfg.model, cfg.proposal
        spec = g  # the run config's grid section is the geometry grid's config
        self.scene_kind = scene_kind
        indoor = scene_kind == "indoor"
        r = init_radius(m, camera_centers) if indoor else m.sphere_radius
        self.geometry = GeometryNet(spec, m.geo_hidden, m.z_dim, r, inside_out=indoor, grid_impl=g.impl)
        e = self.geometry.grid.out_dim
        self.uncertainty = (UncertaintyNet(e, m.unc_hidden, m.unc_layers, m.var_floor, m.var_init)
                            if m.uncertainty else None)
        # phi_u's own copy of the grid, filled at the stage switch (freeze_uncertainty): see there
        self.unc_grid = (make_grid(spec, g.impl).requires_grad_(False)
                         if m.uncertainty and m.unc_features == "frozen" else None)
        self.register_buffer("unc_frozen", torch.zeros((), dtype=torch.bool))
        codes = 0 if m.appearance == "none" else m.appearance_dim  # auto unresolved (old runs): codes
        self.color = ColorNet(m.z_dim, n_images, m.color_hidden, m.color_layers, codes, m.dir_freq, m.exposure)
        s0 = cfg.schedule.s_start
        self.scale = ScaleNet(m.z_dim, m.scale_conditioning, init=s0, floor=m.scale_floor)
        self.noise = (ImageNoise(n_images, cfg.loss.nll_noise)
                      if cfg.loss.nll_noise > 0 and m.uncertainty else None)  # the NLL's per-image noise (ours)
        bg = cfg.render.background
        if bg == "auto":  # not resolved against a scene (see train.backgrounds): the kind alone decides
            bg = "nerf++" if scene_kind == "outdoor" else "none"
        self.background: nn.Module | None = None
        if bg == "nerf++":
            self.background = BackgroundField(HashGridConfig(n_levels=m.bg_levels, n_features=2, log2_table=m.bg_log2_table, base_res=16, finest_res=m.bg_finest, init_scale=1e-4, bound=2.0),
                                              m.bg_hidden, grid_impl=g.impl, view_dependent=m.bg_view_dependent)
        elif bg == "constant":
            self.background = ConstantBackground(tuple(cfg.render.bg_init) or (0.5, 0.5, 0.5))
        self.proposals = nn.ModuleList(
            ProposalField(HashGridConfig(n_levels=p.n_levels, n_features=2, log2_table=p.log2_table, base_res=16, finest_res=fin, init_scale=1e-4), p.hidden, grid_impl=g.impl)
            for fin in p.finest) if p.enabled else nn.ModuleList()
        self.final_var_cap = float(final_var_cap)

    def variance(self, x: torch.Tensor, feats: torch.Tensor, cap: float | None = None) -> torch.Tensor | None:
        """beta_f^2, bounded by `cap` (default: the cap at the end of the run, for meshes)."""
        raw = self.raw_variance(x, feats)
        return None if raw is None else bound_variance(raw, self.final_var_cap if cap is None else cap)

    def raw_variance(self, x: torch.Tensor, feats: torch.Tensor) -> torch.Tensor | None:
        """phi_u's own output, before the bound (the health check watches it run away).

        After the stage switch phi_u reads the frozen copy of the features (`feats` of the live grid are
        ignored then)."""
        if self.uncertainty is None:
            return None
        if self.unc_grid is not None and bool(self.unc_frozen):
            with torch.no_grad():
                feats = self.unc_grid(x)
        return self.uncertainty(x, feats)

    def freeze_uncertainty(self) -> None:
        """Stage 2 freezes phi_u (sec. 3.5) and, with model.unc_features=frozen, the grid features it reads.

        Why a copy: the geometry grid keeps training in stage 2, so a frozen phi_u reading it live would map
        features it never saw to variances (the stage-2 adaptive weights and the mesh's per-vertex variance).
        Idempotent: a run resumed in stage 2 keeps the copy from its checkpoint.
        """
        if self.uncertainty is None:
            return
        self.uncertainty.requires_grad_(False)
        for p in self.uncertainty.parameters():
            p.grad = None
        if self.unc_grid is not None and not bool(self.unc_frozen):
            self.unc_grid.load_state_dict(self.geometry.grid.state_dict())
            self.unc_frozen.fill_(True)

    def load_state_dict(self, state, strict: bool = True):  # type: ignore[override]
        """Checkpoints of runs before phi_u had its own feature copy: such a run reads the grid live."""
        state = dict(state)
        if self.unc_grid is not None and not any(k.startswith("unc_grid.") for k in state):
            for k, v in self.unc_grid.state_dict().items():
                state[f"unc_grid.{k}"] = v
            state["unc_frozen"] = torch.zeros((), dtype=torch.bool)
        state.setdefault("unc_frozen", torch.zeros((), dtype=torch.bool))
        return super().load_state_dict(state, strict=strict)


def variance_cap(bound: float, s_cap: float) -> float:
    """The largest beta_f^2: (bound * current scale cap)^2; 0 = unbounded.

    Why: the NLL's optimum is beta_C = |C - C_gt|, and while the colour is still wrong (an unmasked object
    without a background model, early real captures) the only way to raise beta_C is a larger beta_f, which
    ran away from 1e-4 to 84 (DTU scan24: 0.002 -> 1.25 in 75 steps). An SDF draw a few density scales wide
    already spans the whole opacity transition, so variance beyond that carries no information.
    """
    return float((bound * s_cap) ** 2) if bound > 0 else 0.0


def bound_variance(var: torch.Tensor, cap: float) -> torch.Tensor:
    """Smooth bound cap * x / sqrt(1 + x^2), x = var / cap: identity for var << cap (relative change x^2 / 2),
    never above cap, and its gradient (1 + x^2)^-1.5 stays nonzero far past the bound (a hard clamp, or tanh,
    would park phi_u there with no way back)."""
    if cap <= 0:
        return var
    x = var / cap
    return cap * x * torch.rsqrt(1.0 + x * x)
