"""Surface normals from a z-depth map: the local plane through each pixel's back-projected neighbours.

Why: MonoSDF's normal prior comes from a monocular network we cannot ship; a user with depth (phone LiDAR,
RGB-D) has the normals in the depth already, to first order. Pixels where a neighbour has no depth, or the
depth jumps across an occlusion edge, get no normal (zeros), so the prior never spans two surfaces.
"""

from __future__ import annotations

import numpy as np

MAX_JUMP = 0.05  # relative depth change between opposite neighbours above which the pixel is an edge


def normals_from_depth(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(H, W) z-depth (0 = none) -> (H, W, 3) unit normals in camera axes (OpenCV: x right, y down, z
    forward), facing the camera; zeros where undefined (borders, missing depth, occlusion edges)."""
    z = np.asarray(depth, dtype=np.float64)
    h, w = z.shape
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    p = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)
    out = np.zeros((h, w, 3), dtype=np.float32)
    if h < 3 or w < 3:
        return out
    du = p[1:-1, 2:] - p[1:-1, :-2]
    dv = p[2:, 1:-1] - p[:-2, 1:-1]
    n = np.cross(du, dv)
    c = z[1:-1, 1:-1]
    nb = np.stack([z[1:-1, 2:], z[1:-1, :-2], z[2:, 1:-1], z[:-2, 1:-1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        jump = np.maximum(np.abs(nb[0] - nb[1]), np.abs(nb[2] - nb[3])) / c
        norm = np.linalg.norm(n, axis=-1)
        ok = (c > 0) & np.all(nb > 0, axis=0) & (jump < MAX_JUMP) & (norm > 0)
        n = n / norm[..., None]
    facing = np.where((n * p[1:-1, 1:-1]).sum(-1) > 0, -1.0, 1.0)  # towards the camera: n . p < 0
    out[1:-1, 1:-1] = np.where(ok[..., None], n * facing[..., None], 0.0)
    return out
