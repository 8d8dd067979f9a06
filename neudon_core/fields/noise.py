"""A learned colour noise per image for the NLL (ours, `loss.nll_noise`; not in the paper).

Why: the paper's beta_C^2 comes from the SDF draws alone, and the NLL's optimum is beta_C = |C - C_gt|. A real
capture's residual has a floor the geometry cannot explain (sensor noise, exposure and white-balance changes,
highlights), so the only way to reach it is a larger beta_f: phi_u runs to the variance cap everywhere and the
variance stops ranking anything (examples/benchmarks.md). A noise sigma_i per image, added in quadrature,
takes that floor, and beta_f is left with what exceeds it.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class ImageNoise(nn.Module):
    def __init__(self, n_images: int, init: float):
        super().__init__()
        self.log_sigma = nn.Parameter(torch.full((max(n_images, 1),), math.log(init)))

    def forward(self, image_ids: torch.Tensor | None) -> torch.Tensor:
        """sigma_i^2 of each ray's image (R,); the images' mean for None (held-out views)."""
        var = torch.exp(2.0 * self.log_sigma)
        return var.mean().expand(1) if image_ids is None else var[image_ids]
