"""SDF -> density / opacity conversions, one function per formula."""

from __future__ import annotations

import torch


def volsdf_density(f: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """VolSDF (supp. eq. 1): f >= 0: 1/(2s) exp(-f/s); f < 0: 1/s (1 - 1/2 exp(f/s))."""
    e = torch.exp(-f.abs() / s)
    return torch.where(f >= 0, 0.5 * e / s, (1.0 - 0.5 * e) / s)


def tuvr_density(f: torch.Tensor, fprime: torch.Tensor, s: torch.Tensor, fprime_min: float = 0.1) -> torch.Tensor:
    """TUVR (supp. eq. 2): f replaced by f/|f'| (f' = grad f . d, clamped), factors 1/s and 2/s."""
    g = f / fprime.abs().clamp_min(fprime_min)
    e = torch.exp(-g.abs() / s)
    return torch.where(g >= 0, e / s, 2.0 * (1.0 - 0.5 * e) / s)


def alpha_from_density(sigma: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """alpha_i = 1 - exp(-sigma_i delta_i) (eq. 1)."""
    return 1.0 - torch.exp(-sigma * delta)


def neus_alpha(f: torch.Tensor, cos: torch.Tensor, delta: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """NeuS logistic opacity from section-end SDFs estimated with f' = cos (NeuS eq. 13), scale s = 1/inv_s."""
    c = -torch.relu(-cos)
    prev = torch.sigmoid((f - c * delta * 0.5) / s)
    nxt = torch.sigmoid((f + c * delta * 0.5) / s)
    return ((prev - nxt + 1e-5) / (prev + 1e-5)).clamp(0.0, 1.0)


def alpha_for(kind: str, f, fprime, delta, s, fprime_min: float = 0.1) -> torch.Tensor:
    """Opacity of each sample for density `kind` (volsdf | tuvr | neus); broadcasts over MC draws."""
    if kind == "volsdf":
        return alpha_from_density(volsdf_density(f, s), delta)
    if kind == "tuvr":
        return alpha_from_density(tuvr_density(f, fprime, s, fprime_min), delta)
    if kind == "neus":
        return neus_alpha(f, fprime, delta, s)
    raise ValueError(f"unknown density {kind!r}")
