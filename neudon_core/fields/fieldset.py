"""All trainable fields of one run, built from the config (so a checkpoint rebuilds exactly)."""

from __future__ import annotations

import torch
from torch import nn

from .background import BackgroundField
from .color import ColorNet
from .geometry import GeometryNet
from .encoding import HashGridConfig
from .proposal import ProposalField
from .scale import ScaleNet
from .uncertainty import UncertaintyNet


INDOOR_CAMERA_MARGIN = 1.25


def init_radius(m, camera_centers) -> float:
    """Radius of the inside-out init sphere: every camera must start in free space.

    Why: a camera that starts inside the solid side renders every ray opaque at its first sample, and the
    colour network can paint the image right there, so nothing pushes the surface away again. On the
    built-in room the old fixed radius 0.5 left 28 % of the cameras inside (noisy 64-wide init) and 60 %
    at the end of the fit (F1@0.01 0.03). The 25 % margin keeps them well clear of the init surface (the
    inside-out init is within ~2 % of a sphere, see GeometryNet._geometric_init).
    """
    if m.indoor_radius > 0:
        return float(m.indoor_radius)
    if camera_centers is None or len(camera_centers) == 0:
        return float(m.sphere_radius)
    far = float(torch.as_tensor(camera_centers, dtype=torch.float64).norm(dim=-1).max())
    return max(float(m.sphere_radius), INDOOR_CAMERA_MARGIN * far)


class FieldSet(nn.Module):
    def __init__(self, cfg, n_images: int, scene_kind: str, camera_centers=None):
        super().__init__()
        g, m, p = cfg.grid, cfg.model, cfg.proposal
        spec = HashGridConfig(g.n_levels, g.n_features, g.log2_table, g.base_res, g.finest_res, 1.0, g.init_scale)
        self.scene_kind = scene_kind
        indoor = scene_kind == "indoor"
        r = init_radius(m, camera_centers) if indoor else m.sphere_radius
        self.geometry = GeometryNet(spec, m.geo_hidden, m.z_dim, r, inside_out=indoor, grid_impl=g.impl)
        e = self.geometry.grid.out_dim
        self.uncertainty = (UncertaintyNet(e, m.unc_hidden, m.unc_layers, m.var_floor, m.var_init)
                            if m.uncertainty else None)
        self.color = ColorNet(m.z_dim, n_images, m.color_hidden, m.color_layers, m.appearance_dim, m.dir_freq)
        s0 = cfg.schedule.s_start
        self.scale = ScaleNet(m.z_dim, m.scale_conditioning, init=s0, floor=m.scale_floor)
        use_bg = cfg.render.background == "nerf++" or (cfg.render.background == "auto" and scene_kind == "outdoor")
        self.background = (BackgroundField(HashGridConfig(m.bg_levels, 2, m.bg_log2_table, 16, m.bg_finest, 2.0, 1e-4),
                                           m.bg_hidden, grid_impl=g.impl) if use_bg else None)
        self.proposals = nn.ModuleList(
            ProposalField(HashGridConfig(p.n_levels, 2, p.log2_table, 16, fin, 1.0, 1e-4), p.hidden, grid_impl=g.impl)
            for fin in p.finest) if p.enabled else nn.ModuleList()

    def variance(self, x: torch.Tensor, feats: torch.Tensor) -> torch.Tensor | None:
        return None if self.uncertainty is None else self.uncertainty(x, feats)
