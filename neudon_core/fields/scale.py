"""Scale network phi_s: the uncertainty-aware density scale s_u (sec. 3.4, eq. 10).

s = min(s_u, bound(step)): the bound falls from infinity in each stage (method.schedules.s_bound), so phi_s
is free early in a stage and every surface still sharpens by its end.
`conditioning` gives the ablations: "position" (z), "position+direction" (z, d),
"position+direction+uncertainty" (z, d, beta_f^2, the default); "global" is one learnable scalar (VolSDF/NeuS).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .color import dir_enc_dim, frequency_encoding

CONDITIONINGS = ("position", "position+direction", "position+direction+uncertainty", "global")


class ScaleNet(nn.Module):
    def __init__(self, z_dim: int, conditioning: str = "position+direction+uncertainty", init: float = 0.1,
                 floor: float = 1e-4, dir_freq: int = 2):
        super().__init__()
        if conditioning not in CONDITIONINGS:
            raise ValueError(f"unknown scale conditioning {conditioning!r}")
        self.conditioning = conditioning
        self.uses_direction = conditioning in ("position+direction", "position+direction+uncertainty")
        self.uses_variance = conditioning == "position+direction+uncertainty"
        self.floor = floor
        self.dir_freq = dir_freq
        raw = math.log(math.expm1(max(init - floor, 1e-8)))
        if conditioning == "global":
            self.raw = nn.Parameter(torch.tensor(raw))
            self.lin = None
        else:
            n_in = z_dim
            if self.uses_direction:
                n_in += dir_enc_dim(dir_freq)
            if self.uses_variance:
                n_in += 1
            self.lin = nn.Linear(n_in, 1)
            with torch.no_grad():
                self.lin.weight.mul_(0.01)
                self.lin.bias.fill_(raw)

    def forward(self, z: torch.Tensor, view_dir: torch.Tensor | None, var: torch.Tensor | None) -> torch.Tensor:
        """-> s_u (N,) > floor."""
        if self.lin is None:
            return (nn.functional.softplus(self.raw) + self.floor).expand(z.shape[0])
        parts = [z]
        if self.uses_direction:
            parts.append(frequency_encoding(view_dir, self.dir_freq))
        if self.uses_variance:
            # log-variance: beta_f^2 spans decades, a linear layer needs it on a usable scale
            parts.append(torch.log(var)[:, None] if var is not None else torch.zeros_like(z[:, :1]))
        return nn.functional.softplus(self.lin(torch.cat(parts, -1))[:, 0]) + self.floor
