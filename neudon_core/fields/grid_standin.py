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
        self._pow2 = all((sz & (sz - 1)) == 0 for sz, d in zip(sizes, dense) if not d)

    def level_mask(self, n_active: int) -> None:
        """Coarse-to-fine: zero the features of levels >= n_active (Neuralangelo)."""
        m = torch.zeros_like(self.mask)
        m[: max(1, min(n_active, self.spec.n_levels))] = 1.0
        self.mask.copy_(m)

    def _lookup(self, x: torch.Tensor):
        """Per-dimension corner terms combined by broadcasting: the (N, L, 8) work is one add/xor + gather."""
        b = self.spec.bound
        u = ((x.clamp(-b, b) + b) / (2 * b))[:, None, :] * self.res[None, :, None]  # (N, L, 3)
        i0 = torch.minimum(torch.floor(u), (self.res - 1)[None, :, None])
        w = u - i0  # (N, L, 3)
        i0 = i0.long()
        i01 = torch.stack([i0, i0 + 1], dim=-1)  # (N, L, 3, 2)
        r1 = (self.res_i + 1)[None, :, None]
        # dense: x + y r1 + z r1^2; hashed: x p0 ^ y p1 ^ z p2 (mod size)
        dx, dy, dz = i01[:, :, 0], i01[:, :, 1] * r1, i01[:, :, 2] * r1 * r1
        dense_idx = dx[:, :, None, None, :] + dy[:, :, None, :, None] + dz[:, :, :, None, None]
        hx, hy, hz = i01[:, :, 0] * PRIMES[0], i01[:, :, 1] * PRIMES[1], i01[:, :, 2] * PRIMES[2]
        hashed = (hx[:, :, None, None, :] ^ hy[:, :, None, :, None] ^ hz[:, :, :, None, None])
        hashed = hashed & (self.sizes[None, :, None, None, None] - 1) if self._pow2 else hashed % self.sizes[None, :, None, None, None]
        idx = torch.where(self.dense[None, :, None, None, None], dense_idx, hashed) + self.offsets[None, :, None, None, None]
        g = nn.functional.embedding(idx.reshape(x.shape[0], -1, 8), self.table)  # (N, L, 8, F); corner = (z, y, x) bits
        wx = torch.stack([1 - w[..., 0], w[..., 0]], -1)  # (N, L, 2)
        wy = torch.stack([1 - w[..., 1], w[..., 1]], -1)
        wz = torch.stack([1 - w[..., 2], w[..., 2]], -1)
        return g, (wx, wy, wz)

    @staticmethod
    def _weights(wx, wy, wz):
        return (wz[:, :, :, None, None] * wy[:, :, None, :, None] * wx[:, :, None, None, :]).flatten(2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g, (wx, wy, wz) = self._lookup(x)
        wt = self._weights(wx, wy, wz)  # (N, L, 8)
        feats = torch.einsum("nlc,nlcf->nlf", wt, g) * self.mask[None, :, None]
        return feats.reshape(x.shape[0], -1)

    def forward_with_jacobian(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g, (wx, wy, wz) = self._lookup(x)
        wt = self._weights(wx, wy, wz)
        feats = torch.einsum("nlc,nlcf->nlf", wt, g) * self.mask[None, :, None]
        sgn = torch.tensor([-1.0, 1.0], device=x.device, dtype=wx.dtype)[None, None].expand_as(wx)
        dw = torch.stack([self._weights(sgn, wy, wz), self._weights(wx, sgn, wz), self._weights(wx, wy, sgn)], -1)
        scale = (self.res / (2 * self.spec.bound) * self.mask)[None, :, None, None]  # du/dx, masked levels off
        jac = torch.einsum("nlcf,nlck->nlfk", g, dw) * scale
        inside = (x.abs() < self.spec.bound).to(x.dtype)[:, None, None, :]  # clamped outside: constant
        n = x.shape[0]
        return feats.reshape(n, -1), (jac * inside).reshape(n, -1, 3)
