"""Samples along rays: stratified bins, inverse-CDF resampling and the interlevel loss (Mip-NeRF 360)."""

from __future__ import annotations

import torch


def uniform_edges(near: torch.Tensor, far: torch.Tensor, n: int, stratified: bool) -> torch.Tensor:
    """(R,) near/far -> (R, n+1) bin edges, jittered when training."""
    u = torch.linspace(0.0, 1.0, n + 1, device=near.device, dtype=near.dtype)[None].expand(near.shape[0], -1)
    if stratified:
        jit = (torch.rand(near.shape[0], n + 1, device=near.device, dtype=near.dtype) - 0.5) / n
        u = (u + jit).clamp(0.0, 1.0)
        u, _ = torch.sort(u, dim=-1)
        u = torch.cat([torch.zeros_like(u[:, :1]), u[:, 1:-1], torch.ones_like(u[:, :1])], -1)
    return near[:, None] + (far - near)[:, None] * u


def sample_pdf(edges: torch.Tensor, weights: torch.Tensor, n: int, stratified: bool, pad: float = 0.01) -> torch.Tensor:
    """Resample n+1 edges from the piecewise-constant pdf of `weights` (R, M) over `edges` (R, M+1)."""
    w = weights.detach() + pad / weights.shape[-1]
    pdf = w / w.sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, -1)], -1).clamp(max=1.0)
    cdf[:, -1] = 1.0
    u = torch.linspace(0.0, 1.0, n + 1, device=edges.device, dtype=edges.dtype)[None].expand(edges.shape[0], -1)
    if stratified:
        u = (u + (torch.rand_like(u) - 0.5) / n).clamp(0.0, 1.0)
        u, _ = torch.sort(u, -1)
    u = u.contiguous()
    idx = torch.searchsorted(cdf, u, right=True).clamp(1, cdf.shape[-1] - 1)
    c0, c1 = cdf.gather(-1, idx - 1), cdf.gather(-1, idx)
    e0, e1 = edges.detach().gather(-1, idx - 1), edges.detach().gather(-1, idx)
    t = (u - c0) / (c1 - c0).clamp_min(1e-8)
    out = e0 + t.clamp(0, 1) * (e1 - e0)
    out[:, 0] = edges[:, 0].detach()
    out[:, -1] = edges[:, -1].detach()
    out, _ = torch.sort(out, -1)
    return out


def outer_weights(edges_q: torch.Tensor, edges_p: torch.Tensor, w_p: torch.Tensor) -> torch.Tensor:
    """For each bin of edges_q, the total weight of the bins of (edges_p, w_p) that overlap it."""
    cdf = torch.cat([torch.zeros_like(w_p[:, :1]), torch.cumsum(w_p, -1)], -1)
    lo = (torch.searchsorted(edges_p.contiguous(), edges_q[:, :-1].contiguous(), right=True) - 1).clamp(0, w_p.shape[-1])
    hi = torch.searchsorted(edges_p.contiguous(), edges_q[:, 1:].contiguous(), right=False).clamp(0, w_p.shape[-1])
    return cdf.gather(-1, hi) - cdf.gather(-1, lo)


def interlevel_loss(edges_f: torch.Tensor, w_f: torch.Tensor, edges_p: torch.Tensor, w_p: torch.Tensor,
                    eps: float = 1e-7) -> torch.Tensor:
    """Mip-NeRF 360 eq. 13: the proposal must bound the final weights from above (final side detached)."""
    w_f = w_f.detach()
    bound = outer_weights(edges_f.detach(), edges_p, w_p)
    return (torch.clamp(w_f - bound, min=0) ** 2 / (w_f + eps)).sum(-1).mean()


def distortion_loss(edges: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Mip-NeRF 360's distortion loss (eq. 15) of weights `w` (R, M) over bins `edges` (R, M+1): small when each
    ray's weight sits in one short interval. Mean over rays."""
    mids = 0.5 * (edges[:, 1:] + edges[:, :-1])
    pair = (w[:, :, None] * w[:, None, :] * (mids[:, :, None] - mids[:, None, :]).abs()).sum((1, 2))
    own = (w**2 * (edges[:, 1:] - edges[:, :-1])).sum(1) / 3.0
    return (pair + own).mean()
