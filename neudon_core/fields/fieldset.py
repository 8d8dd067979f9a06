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


class FieldSet(nn.Module):
    def __init__(self, cfg, n_images: int, scene_kind: str):
        super().__init__()
        g, m, p = cfg.grid, cfg.model, cfg.proposal
        spec = HashGridConfig(g.n_levels, g.n_features, g.log2_table, g.base_res, g.finest_res, 1.0, g.init_scale)
        self.scene_kind = scene_kind
        self.geometry = GeometryNet(spec, m.geo_hidden, m.z_dim, m.sphere_radius, inside_out=scene_kind == "indoor",
                                    grid_impl=g.impl)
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
