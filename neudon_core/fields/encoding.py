"""Multiresolution hash-grid encoding (METHOD.md "Fields / Encoding"), with a sparse-gradient fast path.

Why two implementations: a paper-size table (16 x 2^19 x 8 = 67M parameters) written the obvious way makes
every step zero, fill and Adam-update a dense 268 MB gradient although one batch touches a few percent of the
rows. The "fast" path gives the table a *sparse* (row-restricted, coalesced) gradient, which
`neudon_core.optim.LazyAdamW` turns into an update of those rows only. On a CPU the fast path runs fused
numba kernels (`hashgrid_cpu`) wherever the input needs no gradient (ray samples, numerical-gradient taps,
`forward_with_jacobian` of detached points: everything training does), and differentiable torch ops
(`hashgrid_sparse`) where it does. The "reference" path is the plain dense-parameter PyTorch version; it
is kept so tests can check the fast path against it.

Layout shared by both paths (so their state dicts are interchangeable): one flat table `(rows, F)`; level `l`
owns rows `offsets[l] : offsets[l] + sizes[l]`. A level whose `(res+1)^3` fits the table size is indexed
densely (`x + y (res+1) + z (res+1)^2`, and only gets `(res+1)^3` rows); finer levels are hashed with the
primes (1, 2654435761, 805459861) mod 2^log2_table. Interpolation is trilinear.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from neudon_core.errors import ConfigError
from neudon_core.fields import hashgrid_cpu
from neudon_core.fields.grid_spec import IMPLS, HashGridConfig
from neudon_core.fields.hashgrid_sparse import interpolate

__all__ = ["HashGrid", "HashGridConfig", "IMPLS", "PRIMES", "parameter_groups"]

PRIMES = (1, 2654435761, 805459861)


_INDEX_CHUNK = 4096  # points per chunk of the fast path's integer index maths
_CORNERS = torch.tensor([[(c >> k) & 1 for k in range(3)] for c in range(8)], dtype=torch.long)  # (8, 3)


class HashGrid(nn.Module):
    """(N, 3) points in [-bound, bound]^3 -> (N, n_levels * n_features) features.

    `impl="fast"`: the table gets a sparse, coalesced gradient (only the rows the batch touched); optimise
    it with `LazyAdamW` (see `parameter_groups`). `impl="reference"`: plain dense gradient. Both support
    gradients w.r.t. the input and double backward (`autograd.grad(..., create_graph=True)`).
    """

    def __init__(self, cfg: HashGridConfig, impl: str = "fast"):
        super().__init__()
        cfg.validate()
        if impl not in IMPLS:
            raise ConfigError(f"hash grid: impl must be one of {IMPLS} (got {impl!r})")
        self.cfg = cfg
        self.impl = impl
        self.out_dim = cfg.n_levels * cfg.n_features
        T = 2**cfg.log2_table
        res = cfg.resolutions()
        sizes, hashed = [], []
        for r in res:
            dense = (r + 1) ** 3 <= T
            sizes.append((r + 1) ** 3 if dense else T)
            hashed.append(not dense)
        offsets = [0]
        for s in sizes[:-1]:
            offsets.append(offsets[-1] + s)
        self.resolutions = res
        self.sizes = sizes
        self.hashed = hashed
        self.n_active = cfg.n_levels
        self.register_buffer("_res", torch.tensor(res, dtype=torch.long), persistent=False)
        self.register_buffer("_offsets", torch.tensor(offsets, dtype=torch.long), persistent=False)
        self.register_buffer("_hashed", torch.tensor(hashed, dtype=torch.bool), persistent=False)
        self.register_buffer("_corners", _CORNERS.clone(), persistent=False)
        self.table = nn.Parameter(torch.empty(sum(sizes), cfg.n_features))
        nn.init.uniform_(self.table, -cfg.init_scale, cfg.init_scale)
        self.use_kernels = True  # fast path on CPU: fused numba kernels where no input gradient is needed
        self._meta = None
        self.pending = None  # inside fields.grad_merge.merged_table_grads: where this step's calls read the table

    def _kernel_meta(self):
        if self._meta is None:
            self._meta = hashgrid_cpu.LevelMeta(self)
        return self._meta

    def _keep_for_backward(self) -> bool:
        """Whether the kernels must keep corner rows and weights: a table gradient can be asked for."""
        return torch.is_grad_enabled() and self.table.requires_grad

    def _table_in(self) -> Tensor:
        """The table this call reads: the parameter, or its alias for a step's later calls (fields.grad_merge)."""
        if self.pending is None or not self._keep_for_backward():
            return self.table
        return self.pending.table_for_call(self.table)

    @property
    def sparse(self) -> bool:
        return self.impl == "fast"

    def level_mask(self, n_active: int) -> None:
        """Coarse-to-fine (Neuralangelo): levels >= n_active output zeros and get no gradient."""
        self.n_active = int(max(0, min(self.cfg.n_levels, n_active)))

    # -- fast path: level-major, per-axis factors -------------------------------------------------------
    def _fast_weights(self, x: Tensor, with_dw: bool) -> tuple[Tensor, Tensor]:
        """Rows (La, N, 8) and weights (La, N, 8, K): K=1 trilinear weights, K=4 adds d weight / d x_k.

        Corner c = bx + 2 by + 4 bz. Index and weight factors are formed per axis (2 values each) and
        combined by broadcasting, which is 4x less integer work than forming 8 corners x 3 axes.
        """
        La = self.n_active
        cfg = self.cfg
        res = self._res[:La]
        resf = res.to(x.dtype)[:, None, None]
        u = (((x / cfg.bound) + 1.0) * 0.5).clamp(0.0, 1.0)
        pos = u[None] * resf  # (La, N, 3)
        p0 = torch.minimum(pos.detach().floor().long(), (res - 1)[:, None, None])
        frac = pos - p0.to(x.dtype)
        with torch.no_grad():
            idx = torch.empty((La, x.shape[0], 8), dtype=torch.long, device=x.device)
            chunk = _INDEX_CHUNK if x.device.type == "cpu" else max(1, x.shape[0])  # CPU: temporaries stay in cache
            for start in range(0, x.shape[0], chunk):
                idx[:, start : start + chunk] = self._fast_index(p0[:, start : start + chunk])
        fac = torch.stack([1.0 - frac, frac], dim=-1)  # (La, N, 3, 2)
        fx, fy, fz = fac[:, :, 0, None, None, :], fac[:, :, 1, None, :, None], fac[:, :, 2, :, None, None]
        w = (fz * fy * fx).reshape(La, -1, 8)
        if not with_dw:
            return idx, w[..., None]
        inside = ((x >= -cfg.bound) & (x <= cfg.bound)).to(x.dtype)  # clamped coordinates have no slope
        s = resf * (0.5 / cfg.bound) * inside[None]  # (La, N, 3): d pos / d x
        sign = torch.tensor([-1.0, 1.0], dtype=x.dtype, device=x.device)
        dx = sign * s[:, :, 0, None]
        dy = sign * s[:, :, 1, None]
        dz = sign * s[:, :, 2, None]
        wx = (fz * fy * dx[:, :, None, None, :]).reshape(La, -1, 8)
        wy = (fz * dy[:, :, None, :, None] * fx).reshape(La, -1, 8)
        wz = (dz[:, :, :, None, None] * fy * fx).reshape(La, -1, 8)
        return idx, torch.stack([w, wx, wy, wz], dim=-1)

    def _fast_index(self, p0: Tensor) -> Tensor:
        """(La, n, 3) lower cell corners -> (La, n, 8) global table rows."""
        La = p0.shape[0]
        res = self._res[:La]
        c = torch.stack([p0, p0 + 1], dim=-1)  # (La, n, 3, 2) integer corner coordinates per axis
        stride = (res + 1)[:, None, None]
        hashed = self._hashed[:La][:, None, None]
        mask = 2**self.cfg.log2_table - 1
        tx = c[:, :, 0]
        ty = torch.where(hashed, c[:, :, 1] * PRIMES[1], c[:, :, 1] * stride)
        tz = torch.where(hashed, c[:, :, 2] * PRIMES[2], c[:, :, 2] * stride * stride)
        tz, ty, tx = tz[..., :, None, None], ty[..., None, :, None], tx[..., None, None, :]
        idx_dense = tx + ty + tz
        idx_hash = (tx ^ ty ^ tz) & mask
        idx = torch.where(hashed[..., None, None], idx_hash, idx_dense).reshape(La, -1, 8)
        return idx + self._offsets[:La][:, None, None]

    # -- reference path: the plain version ---------------------------------------------------------------
    def _corners_and_weights(self, x: Tensor, with_dw: bool):
        """Row index (N, La, 8), trilinear weights (N, La, 8) and, if asked, d weight / d x (N, La, 8, 3)."""
        La = self.n_active
        cfg = self.cfg
        res = self._res[:La]
        u = ((x / cfg.bound) + 1.0) * 0.5
        u = u.clamp(0.0, 1.0)
        pos = u[:, None, :] * res.to(x.dtype)[None, :, None]  # (N, La, 3)
        p0 = torch.minimum(pos.detach().floor().long(), (res - 1)[None, :, None])
        frac = pos - p0.to(x.dtype)  # (N, La, 3), differentiable in x
        corner = p0[:, :, None, :] + self._corners[None, None]  # (N, La, 8, 3)
        stride = (res + 1)[None, :, None]
        dense_idx = corner[..., 0] + corner[..., 1] * stride + corner[..., 2] * stride * stride
        mask = 2**cfg.log2_table - 1
        hash_idx = (corner[..., 0] * PRIMES[0]) ^ (corner[..., 1] * PRIMES[1]) ^ (corner[..., 2] * PRIMES[2])
        hash_idx = hash_idx & mask
        idx = torch.where(self._hashed[:La][None, :, None], hash_idx, dense_idx) + self._offsets[:La][None, :, None]
        off = self._corners.to(x.dtype)  # (8, 3)
        # per-axis linear factors for every corner: frac where the corner offset is 1, 1 - frac where it is 0
        fac = torch.where(off.bool()[None, None], frac[:, :, None, :], 1.0 - frac[:, :, None, :])  # (N, La, 8, 3)
        w = fac[..., 0] * fac[..., 1] * fac[..., 2]
        if not with_dw:
            return idx, w, None
        # d fac_k / d pos_k = +-1; d pos / d x = res / (2 bound) inside the box, 0 where clamped
        sign = off * 2.0 - 1.0  # (8, 3)
        inside = ((x >= -cfg.bound) & (x <= cfg.bound)).to(x.dtype)  # (N, 3)
        dpos_dx = res.to(x.dtype)[None, :, None] * (0.5 / cfg.bound) * inside[:, None, :]  # (N, La, 3)
        others = torch.stack(
            [fac[..., 1] * fac[..., 2], fac[..., 0] * fac[..., 2], fac[..., 0] * fac[..., 1]], dim=-1
        )  # (N, La, 8, 3)
        dw = others * sign[None, None] * dpos_dx[:, :, None, :]
        return idx, w, dw

    def _gather(self, idx: Tensor) -> Tensor:
        return self._table_in().index_select(0, idx.reshape(-1)).view(*idx.shape, self.cfg.n_features)

    def _pad(self, feats: Tensor) -> Tensor:
        """(N, La, F, ...) -> (N, L * F, ...) with zeros for masked levels."""
        N = feats.shape[0]
        L, F = self.cfg.n_levels, self.cfg.n_features
        if self.n_active < L:
            pad = feats.new_zeros((N, L - self.n_active, *feats.shape[2:]))
            feats = torch.cat([feats, pad], dim=1)
        return feats.reshape(N, L * F, *feats.shape[3:])

    def _check(self, x: Tensor) -> None:
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"HashGrid expects (N, 3) points, got {tuple(x.shape)}")

    # -- public ----------------------------------------------------------------------------------------
    def forward(self, x: Tensor) -> Tensor:
        self._check(x)
        x = x.to(self.table.dtype)
        if self.n_active == 0:
            return x.new_zeros((x.shape[0], self.out_dim))
        if self.impl == "fast":
            if self.use_kernels and hashgrid_cpu.usable(x, self.table):
                return hashgrid_cpu.KernelEncode.apply(x, self._table_in(), self, self._keep_for_backward())
            idx, w = self._fast_weights(x, with_dw=False)
            feats = interpolate(self._table_in(), w, idx)[:, :, 0]  # (La, N, F)
            return self._pad(feats.transpose(0, 1))
        idx, w, _ = self._corners_and_weights(x, with_dw=False)
        g = self._gather(idx)  # (N, La, 8, F)
        feats = (w[..., None] * g).sum(dim=2)  # (N, La, F)
        return self._pad(feats)

    def forward_with_jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Features and their analytic spatial derivative (N, out_dim, 3).

        The derivative is built from the same gathered rows, so a loss on it (eikonal) trains the table with
        one ordinary backward instead of a double backward (METHOD.md: 11x faster step in the prototype).
        It is differentiable w.r.t. the table; w.r.t. x it is treated as piecewise-constant-in-cell data
        (its x-derivative is the mixed second derivative of the trilinear weights, included by autograd).
        """
        self._check(x)
        x = x.to(self.table.dtype)
        N = x.shape[0]
        if self.n_active == 0:
            return x.new_zeros((N, self.out_dim)), x.new_zeros((N, self.out_dim, 3))
        if self.impl == "fast":
            if self.use_kernels and hashgrid_cpu.usable(x, self.table):
                return hashgrid_cpu.KernelEncodeJac.apply(x, self._table_in(), self, self._keep_for_backward())
            idx, w = self._fast_weights(x, with_dw=True)
            out = interpolate(self._table_in(), w, idx).permute(1, 0, 3, 2)  # (N, La, F, 4)
            return self._pad(out[..., 0]), self._pad(out[..., 1:])
        idx, w, dw = self._corners_and_weights(x, with_dw=True)
        g = self._gather(idx)  # (N, La, 8, F)
        feats = (w[..., None] * g).sum(dim=2)  # (N, La, F)
        jac = torch.einsum("nlck,nlcf->nlfk", dw, g)  # (N, La, F, 3)
        return self._pad(feats), self._pad(jac)

    def extra_repr(self) -> str:
        c = self.cfg
        return (
            f"impl={self.impl}, levels={c.n_levels}, features={c.n_features}, table=2^{c.log2_table}, "
            f"res={self.resolutions[0]}..{self.resolutions[-1]}, rows={self.table.shape[0]}"
        )


def parameter_groups(module: nn.Module) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
    """(table parameters with sparse gradients, all other parameters) of `module`, each listed once."""
    sparse_ids = {id(m.table) for m in module.modules() if isinstance(m, HashGrid) and m.sparse}
    sparse, dense, seen = [], [], set()
    for p in module.parameters():
        if id(p) in seen:
            continue
        seen.add(id(p))
        (sparse if id(p) in sparse_ids else dense).append(p)
    return sparse, dense
