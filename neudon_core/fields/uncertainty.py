"""Uncertainty network phi_u: (x, grid features) -> SDF variance beta_f^2 > 0 (sec. 3.2)."""

from __future__ import annotations

import math

import torch
from torch import nn


class UncertaintyNet(nn.Module):
    def __init__(self, in_feats: int, hidden: int = 256, layers: int = 2, floor: float = 1e-6,
                 init_var: float = 1e-4, detach_features: bool = True):
        super().__init__()
        dims = [3 + in_feats] + [hidden] * layers
        mods: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            mods += [nn.Linear(a, b), nn.Softplus(beta=100.0)]
        self.body = nn.Sequential(*mods)
        self.out = nn.Linear(dims[-1], 1)
        self.floor = floor
        self.detach_features = detach_features  # the NLL should shape phi_u, not bend the geometry grid
        with torch.no_grad():
            self.out.weight.mul_(0.01)
            v = max(init_var - floor, 1e-12)
            self.out.bias.fill_(math.log(math.expm1(v)))  # softplus^-1

    def forward(self, x: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        if self.detach_features:
            feats = feats.detach()
        h = self.body(torch.cat([x, feats], dim=-1))
        return nn.functional.softplus(self.out(h)[:, 0]) + self.floor
