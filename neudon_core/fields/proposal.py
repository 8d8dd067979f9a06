"""Proposal density fields (Mip-NeRF 360): tiny hash-grid densities that only place samples."""

from __future__ import annotations

import torch
from torch import nn

from .encoding import HashGridConfig
from .grids import make_grid


class ProposalField(nn.Module):
    def __init__(self, grid: HashGridConfig, hidden: int = 16, grid_impl: str = "auto"):
        super().__init__()
        self.grid = make_grid(grid, grid_impl)
        self.mlp = nn.Sequential(nn.Linear(self.grid.out_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3) -> density (N,) >= 0."""
        return nn.functional.softplus(self.mlp(self.grid(x))[:, 0] - 1.0)
