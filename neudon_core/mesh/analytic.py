"""Exact analytic SDFs (sphere, torus, box) as SurfaceFields: ground truth for tests and benchmarks.

Colour is the normal mapped to RGB and the variance a smooth function of position, so tests can check
that both survive the trip through the PLY.
"""

from __future__ import annotations

import torch


class AnalyticSDF:
    def __init__(self, device: str | torch.device = "cpu"):
        self.device = torch.device(device)

    def sdf(self, x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.detach().requires_grad_(True)
        f = self.sdf(x)
        (g,) = torch.autograd.grad(f.sum(), x)
        return f.detach(), g

    def color(self, x: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        return 0.5 + 0.5 * normal

    def variance(self, x: torch.Tensor) -> torch.Tensor:
        return 1e-3 * (1.0 + x[:, 0]) ** 2 + 1e-5


class SphereSDF(AnalyticSDF):
    def __init__(self, radius: float = 0.6, center=(0.0, 0.0, 0.0), device="cpu"):
        super().__init__(device)
        self.radius = float(radius)
        self.center = torch.tensor(center, dtype=torch.float32, device=self.device)

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.center).norm(dim=-1) - self.radius


class TorusSDF(AnalyticSDF):
    """Torus around the z axis: major radius R, tube radius r."""

    def __init__(self, major: float = 0.55, minor: float = 0.22, device="cpu"):
        super().__init__(device)
        self.major, self.minor = float(major), float(minor)

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        q = torch.stack([x[:, :2].norm(dim=-1) - self.major, x[:, 2]], dim=-1)
        return q.norm(dim=-1) - self.minor


class BoxSDF(AnalyticSDF):
    """Axis-aligned box with sharp edges and corners, half extents `half`."""

    def __init__(self, half=(0.5, 0.35, 0.4), device="cpu"):
        super().__init__(device)
        self.half = torch.tensor(half, dtype=torch.float32, device=self.device)

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        q = x.abs() - self.half
        return q.clamp_min(0.0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0.0)


ANALYTIC = {"sphere": SphereSDF, "torus": TorusSDF, "box": BoxSDF}
