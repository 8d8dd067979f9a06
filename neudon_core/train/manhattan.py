"""A Manhattan-world prior where the photos are plain (ours, RGB only; issue 17).

Why: a surface of one colour is pinned only along its edges; between them any shape renders the same photos,
and the fit keeps what the initialisation left (the built-in room's ceiling stays a dome). Rooms are mostly
three families of planes, so where a pixel shows no texture the rendered normal is pulled to the nearest of
three orthogonal axes; with the edges pinned by colour, the plane through them is the only such surface.

The axes start from the cameras' mean up vector and refine themselves every step (no gradient): the plain
rays' normals are assigned to the nearest axis, each axis moves toward the principal direction of its normals,
and the frame is re-orthogonalised, so a capture whose cameras all pitch down still finds its true vertical.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

PLAIN_GRAD = 0.02  # a pixel is plain when its 3x3 Sobel gradient (grey, 0-1 units per pixel) is below this
EMA = 0.05  # how far the axes move toward each step's estimate
MIN_RAYS = 32  # fewer plain rays on surfaces in a batch: no term, no update


def plain_pixels(img: np.ndarray, thresh: float = PLAIN_GRAD) -> np.ndarray:
    """(H, W, 3) in [0, 1] -> (H, W) bool: no texture around the pixel (blurred grey Sobel below `thresh`)."""
    import cv2

    g = cv2.GaussianBlur(img.astype(np.float32).mean(-1), (3, 3), 0)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0, cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return np.hypot(gx, gy) < thresh


def _orthonormal(m: torch.Tensor) -> torch.Tensor:
    u, _, vh = torch.linalg.svd(m)
    return u @ vh


def initial_frame(up: np.ndarray) -> torch.Tensor:
    """Columns: two horizontal axes and the vertical (the cameras' mean up)."""
    z = up / np.linalg.norm(up)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return torch.tensor(np.stack([x, np.cross(z, x), z], axis=1), dtype=torch.float32)


class ManhattanPrior:
    def __init__(self, up: np.ndarray, device: torch.device):
        self.axes = initial_frame(up).to(device)

    @torch.no_grad()
    def update(self, n: torch.Tensor) -> None:
        """Move the axes toward the principal directions of the normals nearest to each."""
        cos = n @ self.axes
        k = cos.abs().argmax(-1)
        new = self.axes.clone()
        for j in range(3):
            sel = n[k == j]
            if sel.shape[0] < MIN_RAYS // 4:
                continue
            _, vec = torch.linalg.eigh(sel.T @ sel)
            v = vec[:, -1]
            new[:, j] = v if float(v @ self.axes[:, j]) >= 0 else -v
        self.axes = _orthonormal((1 - EMA) * self.axes + EMA * new)

    def loss(self, normal: torch.Tensor, use: torch.Tensor) -> torch.Tensor | None:
        """mean(1 - max_k |n . a_k|) over the rays in `use`; None when too few."""
        if int(use.sum()) < MIN_RAYS:
            return None
        n = F.normalize(normal[use], dim=-1)
        self.update(n.detach())
        return (1.0 - (n @ self.axes).abs().max(-1).values).mean()
