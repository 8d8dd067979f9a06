"""NeRF++ background field for outdoor scenes: a small hash grid on inverted-sphere coordinates.

(x/|x|, 1/|x|) is 4-D; it is embedded injectively in 3-D as x/|x| * (2 - 1/|x|) (radius 1..2), so the
same 3-D hash grid serves it.
"""

from __future__ import annotations

import torch
from torch import nn

from .color import dir_enc_dim, frequency_encoding
from .encoding import HashGridConfig
from .grids import make_grid


def inverted_sphere(x: torch.Tensor) -> torch.Tensor:
    r = x.norm(dim=-1, keepdim=True).clamp_min(1.0)
    return x / r * (2.0 - 1.0 / r)


class BackgroundField(nn.Module):
    def __init__(self, grid: HashGridConfig, hidden: int = 64, dir_freq: int = 4, grid_impl: str = "auto",
                 view_dependent: bool = True):
        """view_dependent False: the colour reads the position only. Why: a desk or a room behind an object is
        mostly diffuse, and with a few photos a direction input lets each photo's surroundings be painted
        for that photo alone (training PSNR up, held-out down)."""
        super().__init__()
        self.grid = make_grid(grid, grid_impl)
        self.dir_freq = dir_freq
        self.view_dependent = view_dependent
        self.density = nn.Sequential(nn.Linear(self.grid.out_dim, hidden), nn.ReLU(), nn.Linear(hidden, 1 + 15))
        n_dir = dir_enc_dim(dir_freq) if view_dependent else 0
        self.rgb = nn.Sequential(nn.Linear(15 + n_dir, hidden), nn.ReLU(), nn.Linear(hidden, 3))

    def forward(self, x: torch.Tensor, view_dir: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World points outside the unit sphere -> (density (N,), rgb (N, 3))."""
        h = self.density(self.grid(inverted_sphere(x)))
        sigma = nn.functional.softplus(h[:, 0] - 1.0)
        feats = [h[:, 1:], frequency_encoding(view_dir, self.dir_freq)] if self.view_dependent else [h[:, 1:]]
        rgb = torch.sigmoid(self.rgb(torch.cat(feats, -1)))
        return sigma, rgb


class ConstantBackground(nn.Module):
    """One learned colour behind everything: unmasked captures on a plain backdrop (studio, white render).

    Why not always NeRF++: where the images show one colour around the object, a single colour is the whole
    truth, costs no samples, and cannot soak up parts of the object the way a free background field can.
    """

    def __init__(self, init_rgb=(1.0, 1.0, 1.0)):
        super().__init__()
        c = torch.as_tensor(init_rgb, dtype=torch.float32).clamp(0.01, 0.99)
        self.raw = nn.Parameter(torch.log(c / (1 - c)))

    def color(self) -> torch.Tensor:
        return torch.sigmoid(self.raw)
