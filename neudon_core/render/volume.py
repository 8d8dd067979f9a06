"""Compositing (eq. 1) and the Monte Carlo propagation of SDF uncertainty to colour (sec. 3.2)."""

from __future__ import annotations

import torch


def weights_from_alpha(alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """alpha (..., S) along the last axis -> (weights T_i alpha_i (..., S), transmittance after the last)."""
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[..., :1]), 1.0 - alpha + 1e-10], -1), -1)
    return trans[..., :-1] * alpha, trans[..., -1]


def mc_sdf_draws(f: torch.Tensor, var: torch.Tensor, n_mc: int, eps: torch.Tensor | None = None) -> torch.Tensor:
    """f_n = f + beta_f eps_n, eps_n ~ N(0, 1), reparameterised; (R, S) -> (R, S, n_mc) in one op.

    `eps` (R, S, n_mc): the standard normal draws, when the caller needs them again (the draws' normals)."""
    if eps is None:
        eps = torch.randn(*f.shape, n_mc, device=f.device, dtype=f.dtype)
    return f[..., None] + torch.sqrt(var)[..., None] * eps


def mc_color_variance(alpha_n: torch.Tensor, rgb: torch.Tensor, bg: torch.Tensor | None) -> torch.Tensor:
    """alpha_n (R, S, N) per-draw opacities; rgb (R, S, N, 3) per-draw colours, or (R, S, 3) one colour
    for every draw; bg (R, 3) or None.

    Returns beta_C^2 (R,): unbiased sample variance of the N composited colours, averaged over RGB.
    """
    w, t_last = weights_from_alpha(alpha_n.transpose(1, 2))  # (R, N, S), (R, N)
    return draw_colors_variance(w, t_last, rgb, bg)


def draw_colors_variance(w: torch.Tensor, t_last: torch.Tensor, rgb: torch.Tensor, bg: torch.Tensor | None) -> torch.Tensor:
    """mc_color_variance from the draws' weights w (R, N, S) and transmittances t_last (R, N)."""
    if rgb.dim() == 3:
        c = torch.einsum("rns,rsk->rnk", w, rgb)
    else:
        c = torch.einsum("rns,rsnk->rnk", w, rgb)
    if bg is not None:
        c = c + t_last[..., None] * bg[:, None, :]
    return c.var(dim=1, unbiased=True).mean(-1)
