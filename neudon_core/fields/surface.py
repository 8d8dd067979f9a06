"""What the mesher and the evaluator need from a trained model, and nothing more.

`neudon mesh` works on any object with these methods (a trained run, an analytic SDF in tests), so the
mesher never imports training code. All coordinates are in the scene's normalised frame.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class SDFField(Protocol):
    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3) points -> (N,) signed distance (negative inside)."""
        ...


@runtime_checkable
class SurfaceField(SDFField, Protocol):
    device: torch.device

    def sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3) -> ((N,) sdf, (N, 3) spatial gradient)."""
        ...

    def color(self, x: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        """(N, 3) points and unit normals -> (N, 3) RGB in [0, 1]; view direction -normal, mean embedding."""
        ...

    def variance(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3) -> (N,) SDF variance beta_f^2 of the uncertainty network."""
        ...
