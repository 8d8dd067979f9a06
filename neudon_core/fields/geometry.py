"""Geometry network phi_g: (x, grid features) -> mean SDF f and feature z, with its exact gradient.

The gradient is built in the forward pass (grid Jacobian + MLP chain rule): far cheaper than autograd's double
backward on CPU (examples/design-notes.md), and still differentiable w.r.t. every parameter (for the eikonal loss).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .encoding import HashGridConfig
from .grids import make_grid

SOFTPLUS_BETA = 100.0


class GeometryNet(nn.Module):
    def __init__(self, grid: HashGridConfig, hidden: int = 256, z_dim: int = 256, sphere_radius: float = 0.5,
                 inside_out: bool = False, grid_impl: str = "auto"):
        super().__init__()
        self.grid = make_grid(grid, grid_impl)
        e = self.grid.out_dim
        self.z_dim = z_dim
        self.lin1 = nn.Linear(3 + e, hidden)
        self.lin2 = nn.Linear(hidden, 1 + z_dim)
        self._geometric_init(sphere_radius, inside_out)

    @torch.no_grad()
    def _geometric_init(self, r: float, inside_out: bool) -> None:
        """SAL/IDR sphere init: f(x) ~ |x| - r (or r - |x| seen from inside a room).

        Inside-out, the hidden units' xyz weights point along a randomly rotated Fibonacci sphere instead of
        IDR's Gaussian draws: sum_k relu(u_k . x) is then a quadrature of |x| * h / 4. Why: with few hidden
        units the Gaussian init is far from a sphere, so a sphere meant to enclose every camera of a room left
        some on the solid side. Objects keep IDR's draws, the demo's measured configuration (examples/design-notes.md).
        """
        h = self.lin1.out_features
        if inside_out:
            rho = math.sqrt(6.0 / h)  # the typical row norm of IDR's N(0, 2/h) weights
            self.lin1.weight[:, :3] = rho * _fibonacci_directions(h)
        else:
            nn.init.normal_(self.lin1.weight[:, :3], 0.0, math.sqrt(2.0) / math.sqrt(h))
        self.lin1.weight[:, 3:].zero_()
        self.lin1.bias.zero_()
        nn.init.normal_(self.lin2.weight, 0.0, 1e-4)
        if inside_out:
            self.lin2.weight[0] = -4.0 / (h * rho)
        else:
            self.lin2.weight[0].normal_(math.sqrt(math.pi) / math.sqrt(h), 1e-4)
        self.lin2.bias.zero_()
        self.lin2.bias[0] = r if inside_out else -r
        # the feature outputs start as random projections so the colour network sees position early
        nn.init.normal_(self.lin2.weight[1:], 0.0, 1.0 / math.sqrt(h))

    def _head(self, x: torch.Tensor, feats: torch.Tensor):
        hpre = self.lin1(torch.cat([x, feats], dim=-1))
        a = nn.functional.softplus(hpre, beta=SOFTPLUS_BETA)
        out = self.lin2(a)
        return hpre, out[:, 0], out[:, 1:]

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """-> (f (N,), z (N, z_dim), grid features (N, E))."""
        feats = self.grid(x)
        _, f, z = self._head(x, feats)
        return f, z, feats

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        """f only (skips the z outputs: numerical gradients evaluate this 4-6 times per sample)."""
        return self.sdf_and_features(x)[0]

    def sdf_and_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(f (N,), grid features (N, E)) without the z outputs."""
        feats = self.grid(x)
        return self._sdf_head(x, feats), feats

    def _sdf_head(self, x: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        hpre = self.lin1(torch.cat([x, feats], dim=-1))
        a = nn.functional.softplus(hpre, beta=SOFTPLUS_BETA)
        return a @ self.lin2.weight[0] + self.lin2.bias[0]

    def forward_with_grad(self, x: torch.Tensor):
        """-> (f, z, feats, grad f (N, 3)) with the gradient from the chain rule, no autograd on x."""
        feats, jac = self.grid.forward_with_jacobian(x)
        hpre, f, z = self._head(x, feats)
        dact = torch.sigmoid(SOFTPLUS_BETA * hpre)  # softplus'
        v = (dact * self.lin2.weight[0][None, :]) @ self.lin1.weight  # (N, 3 + E)
        grad = v[:, :3] + torch.einsum("ne,nek->nk", v[:, 3:], jac.to(v.dtype))
        return f, z, feats, grad

    def numerical_grad(self, x: torch.Tensor, step: torch.Tensor, with_laplacian: bool = False, taps: int = 6,
                       tap_feats: bool = False):
        """Finite-difference gradient with a per-point step (N,) (NeuRodin's stochastic step).

        taps=6: central differences on the axes (the paper); taps=4: the tetrahedron stencil
        g = sum_i k_i f(x + h k_i) / (4 h), k_i in {(1,-1,-1), (-1,-1,1), (-1,1,-1), (1,1,1)}, exact for linear f
        with 4 instead of 6 SDF evaluations (the cpu profile: the grid lookups dominate the step).
        Returns (grad, fsum, taps): fsum with `with_laplacian` (6 taps only) is sum_k f(x +- h e_k), for the
        Laplacian (sum - 6 f(x)) / h^2 of Neuralangelo's curvature loss; taps with `tap_feats` is
        (tap points (N, T, 3), their grid features (N, T, E)), so another field on the same stencil (phi_u's
        variance, for the Monte Carlo normals) needs no grid lookups of its own.
        """
        n = x.shape[0]
        xt = (x[:, None, :] + self._stencil_offsets(x, step, with_laplacian, taps)).reshape(-1, 3)
        ft, feats = self.sdf_and_features(xt)
        return self._stencil_outputs(xt, ft, feats, step, n, taps, with_laplacian, tap_feats)

    def forward_numerical(self, x: torch.Tensor, step: torch.Tensor, with_laplacian: bool = False, taps: int = 6,
                          tap_feats: bool = False):
        """forward(x) and numerical_grad(x, step, ...) with one grid lookup for the points and their taps.

        Why: each grid call's backward gives the table its own sparse gradient, and summing them costs a
        pass over nearly every row (torch's sparse add ~20-35 ms at the cpu profile; a training step's merge,
        fields.grad_merge, ~2.5 ms), besides a second kernel launch. -> (f, z, feats, grad, fsum, taps) as
        the two calls give."""
        n = x.shape[0]
        xt = (x[:, None, :] + self._stencil_offsets(x, step, with_laplacian, taps)).reshape(-1, 3)
        feats_all = self.grid(torch.cat([x, xt]))
        feats, feats_t = feats_all[:n], feats_all[n:]
        _, f, z = self._head(x, feats)
        ft = self._sdf_head(xt, feats_t)
        return (f, z, feats, *self._stencil_outputs(xt, ft, feats_t, step, n, taps, with_laplacian, tap_feats))

    @staticmethod
    def _stencil_offsets(x: torch.Tensor, step: torch.Tensor, with_laplacian: bool, taps: int) -> torch.Tensor:
        if taps == 4:
            if with_laplacian:
                raise ValueError("the Laplacian needs the 6-tap stencil")
            return torch.tensor(TETRA_STENCIL, device=x.device, dtype=x.dtype)[None] * step[:, None, None]  # (N, 4, 3)
        if taps == 6:
            eye = torch.eye(3, device=x.device, dtype=x.dtype)
            return torch.cat([eye, -eye], 0)[None] * step[:, None, None]  # (N, 6, 3)
        raise ValueError(f"numerical gradient taps must be 4 or 6, got {taps}")

    @staticmethod
    def _stencil_outputs(xt, ft, feats, step, n: int, taps: int, with_laplacian: bool, tap_feats: bool):
        ft = ft.reshape(n, taps)
        grad = stencil_grad(ft, step)
        fsum = ft.sum(1) if with_laplacian else None
        extra = (xt.reshape(n, taps, 3), feats.reshape(n, taps, -1)) if tap_feats else None
        return grad, fsum, extra


def stencil_grad(values: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """Gradient from values (N, T) on numerical_grad's stencil (T = 4 tetrahedron or 6 axes) with step (N,)."""
    if values.shape[1] == 4:
        k = torch.tensor(TETRA_STENCIL, device=values.device, dtype=values.dtype)
        return (values @ k) / (4 * step[:, None])
    return (values[:, :3] - values[:, 3:]) / (2 * step[:, None])


def _fibonacci_directions(n: int) -> torch.Tensor:
    """n near-uniform unit vectors (Fibonacci lattice), rotated at random (torch's RNG, so seeded)."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    rz = torch.sqrt(1.0 - z * z)
    u = torch.stack([rz * torch.cos(phi), rz * torch.sin(phi), z], dim=1)
    q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64))
    return (u @ q).float()


TETRA_STENCIL = ((1.0, -1.0, -1.0), (-1.0, -1.0, 1.0), (-1.0, 1.0, -1.0), (1.0, 1.0, 1.0))
