"""A small pure-PyTorch hash grid used until (or where) `neudon_core.fields.encoding` is unavailable.

Why it exists: training must not wait on the encoding issue. It follows the same API (`out_dim`,
`forward`, `forward_with_jacobian`, `level_mask`) so `make_grid` can switch to the real one silently.
The Jacobian is built from the trilinear weights' derivatives, so the analytic SDF gradient needs no
double backward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

PRIMES = (1, 2654435761, 805459861)


@dataclass
class GridSpec:
    n_levels: int = 16
    n_features: int = 8
    log2_table: int = 19
    base_res: int = 32
    finest_res: int = 2048
    bound: float = 1.0
    init_scale: float = 1e-4


class StandInHashGrid(nn.Module):
    """Multiresolution hash grid (dense levels where (res+1)^3 fits the table, hashed above)."""

    def __init__(self, spec: GridSpec):
        super().__init__()
        self.spec = spec
        L, T = spec.n_levels, 2 ** spec.log2_table
        growth = math.exp((math.log(spec.finest_res) - math.log(spec.base_res)) / max(L - 1, 1))
        res, sizes, dense = [], [], []
        for lvl in range(L):
            r = int(math.floor(spec.base_res * growth**lvl))
            n = (r + 1) ** 3
            res.append(r)
            dense.append(n <= T)
            sizes.append(min(n, T))
        offs = [0]
        for s in sizes:
            offs.append(offs[-1] + s)
        self.register_buffer("res", torch.tensor(res, dtype=torch.float32), persistent=False)
        self.register_buffer("res_i", torch.tensor(res, dtype=torch.long), persistent=False)
        self.register_buffer("sizes", torch.tensor(sizes, dtype=torch.long), persistent=False)
        self.register_buffer("dense", torch.tensor(dense), persistent=False)
        self.register_buffer("offsets", torch.tensor(offs[:-1], dtype=torch.long), persistent=False)
        corners = torch.tensor([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], dtype=torch.long)
        self.register_buffer("corners", corners, persistent=False)
        self.table = nn.Parameter(torch.empty(offs[-1], spec.n_features).uniform_(-spec.init_scale, spec.init_scale))
        self.register_buffer("mask", torch.ones(L), persistent=False)
        self.out_dim = L * spec.n_features

    def level_mask(self, n_active: int) -> None:
        """Coarse-to-fine: zero the features of levels >= n_active (Neuralangelo)."""
        m = torch.zeros_like(self.mask)
        m[: max(1, min(n_active, self.spec.n_levels))] = 1.0
        self.mask.copy_(m)

    def _lookup(self, x: torch.Tensor):
        b = self.spec.bound
        u = ((x.clamp(-b, b) + b) / (2 * b))[:, None, :] * self.res[None, :, None]  # (N, L, 3)
        i0 = torch.floor(u).long()
        i0 = torch.minimum(i0, (self.res_i - 1)[None, :, None])
        w = u - i0.to(u.dtype)  # (N, L, 3)
        ic = i0[:, :, None, :] + self.corners[None, None]  # (N, L, 8, 3)
        r1 = (self.res_i + 1)[None, :, None]
        dense_idx = ic[..., 0] + ic[..., 1] * r1 + ic[..., 2] * r1 * r1
        hashed = (ic[..., 0] * PRIMES[0]) ^ (ic[..., 1] * PRIMES[1]) ^ (ic[..., 2] * PRIMES[2])
        hashed = hashed % self.sizes[None, :, None]
        idx = torch.where(self.dense[None, :, None], dense_idx, hashed) + self.offsets[None, :, None]
        g = nn.functional.embedding(idx, self.table)  # (N, L, 8, F)
        c = self.corners.to(u.dtype)  # (8, 3)
        wc = c[None, None] * w[:, :, None, :] + (1 - c[None, None]) * (1 - w[:, :, None, :])  # (N, L, 8, 3)
        return g, wc, c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g, wc, _ = self._lookup(x)
        wt = wc.prod(-1)  # (N, L, 8)
        feats = (g * wt[..., None]).sum(2) * self.mask[None, :, None]
        return feats.reshape(x.shape[0], -1)

    def forward_with_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g, wc, c = self._lookup(x)
        wt = wc.prod(-1)
        feats = (g * wt[..., None]).sum(2) * self.mask[None, :, None]
        sign = 2 * c - 1  # d wc_k / d u_k
        dw = torch.stack(
            [sign[None, None, :, 0] * wc[..., 1] * wc[..., 2],
             sign[None, None, :, 1] * wc[..., 0] * wc[..., 2],
             sign[None, None, :, 2] * wc[..., 0] * wc[..., 1]], dim=-1)  # (N, L, 8, 3)
        scale = (self.res / (2 * self.spec.bound) * self.mask)[None, :, None, None]  # du/dx, masked
        jac = torch.einsum("nlcf,nlck->nlfk", g, dw) * scale
        # outside the bound the clamp makes the features constant
        inside = (x.abs() < self.spec.bound).to(x.dtype)[:, None, None, :]
        jac = jac * inside
        n = x.shape[0]
        return feats.reshape(n, -1), jac.reshape(n, -1, 3)
