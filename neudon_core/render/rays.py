"""Rays from scene cameras (normalised frame, OpenCV axes) and near/far from the unit sphere or box."""

from __future__ import annotations

import numpy as np
import torch


def camera_arrays(scene, indices: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(n, 4) [fx, fy, cx, cy] and (n, 4, 4) normalised c2w for the given frames."""
    intr = np.array([[f.camera.fx, f.camera.fy, f.camera.cx, f.camera.cy] for f in (scene.frames[i] for i in indices)])
    c2w = np.stack([scene.normalization.c2w_normalized(scene.frames[i].camera.c2w) for i in indices])
    return intr, c2w


def pixel_rays(intr: torch.Tensor, c2w: torch.Tensor, px: torch.Tensor, py: torch.Tensor):
    """Per-ray intrinsics (R, 4) and c2w (R, 4, 4), pixel coordinates (R,) (pixel centres at +0.5)."""
    dc = torch.stack([(px - intr[:, 2]) / intr[:, 0], (py - intr[:, 3]) / intr[:, 1], torch.ones_like(px)], -1)
    d = torch.einsum("rij,rj->ri", c2w[:, :3, :3], dc)
    d = d / d.norm(dim=-1, keepdim=True)
    o = c2w[:, :3, 3].expand_as(d).contiguous()
    return o, d


def near_far_sphere(o: torch.Tensor, d: torch.Tensor, radius: float = 1.0, min_near: float = 0.05):
    """Entry/exit of |x| = radius; rays that miss get near = far at the closest point (zero-length)."""
    b = (o * d).sum(-1)
    c = (o * o).sum(-1) - radius**2
    disc = b * b - c
    hit = disc > 0
    sq = torch.sqrt(disc.clamp_min(0))
    near = (-b - sq).clamp_min(min_near)
    far = -b + sq
    tmid = (-b).clamp_min(min_near)
    near = torch.where(hit, near, tmid)
    far = torch.where(hit & (far > near), far, near + 1e-3)
    return near, far, hit


def near_far_box(o: torch.Tensor, d: torch.Tensor, bound: float = 1.0, min_near: float = 0.05):
    """Slab test against [-bound, bound]^3 (indoor scenes, cameras inside)."""
    inv = 1.0 / torch.where(d.abs() < 1e-9, torch.full_like(d, 1e-9), d)
    t0 = (-bound - o) * inv
    t1 = (bound - o) * inv
    near = torch.minimum(t0, t1).amax(-1).clamp_min(min_near)
    far = torch.maximum(t0, t1).amin(-1)
    hit = far > near
    far = torch.where(hit, far, near + 1e-3)
    return near, far, hit
