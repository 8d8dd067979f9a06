"""A Manhattan-world prior where the photos are plain (ours, RGB only; issue 17).

Why: a surface of one colour is pinned only along its edges; between them any shape renders the same photos,
and the fit keeps what the initialisation left (the built-in room's ceiling stays a dome). Rooms are mostly
three families of planes, so where a pixel shows no texture the rendered normal is pulled to the nearest of
three orthogonal axes; with the edges pinned by colour, the plane through them is the only such surface.

The axes come from the photos' straight lines (scene/vanishing.py) and stay fixed: an axis a few degrees off
tilts every wall by as much. Where the photos hold too few lines, the axes start from the cameras' mean up
vector and refine themselves every step (no gradient): the plain rays' normals are assigned to the nearest
axis, each axis moves toward the principal direction of its normals, and the frame is re-orthogonalised.
That drifts with the geometry being learned (examples/design-notes.md), so it is the fallback.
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
    def __init__(self, device: torch.device, up: np.ndarray | None = None, axes: np.ndarray | None = None):
        """Fixed `axes` (columns), or self-refining ones that start from `up`."""
        self.refine = axes is None
        frame = initial_frame(up) if axes is None else torch.tensor(np.asarray(axes), dtype=torch.float32)
        self.axes = frame.to(device)

    @torch.no_grad()
    def update(self, n: torch.Tensor) -> None:
        """Move the axes toward the principal directions of the normals nearest to each."""
        if not self.refine:
            return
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

    def loss(self, normal: torch.Tensor, use: torch.Tensor, form: str = "cos") -> torch.Tensor | None:
        """Over the rays in `use`, the mean distance of each normal to its nearest axis: |n - a| (angle, ~ the
        angle in radians) or 1 - |n . a| (cos, ~ half its square: a wall 5 degrees off costs 0.004 and pulls
        with a gradient that vanishes as it nears the axis); None when too few rays."""
        if int(use.sum()) < MIN_RAYS:
            return None
        n = F.normalize(normal[use], dim=-1)
        self.update(n.detach())
        cos = n @ self.axes
        k = cos.abs().argmax(-1, keepdim=True)
        best = cos.gather(-1, k).squeeze(-1)
        if form == "cos":
            return (1.0 - best.abs()).mean()
        target = self.axes.T[k.squeeze(-1)] * torch.sign(best).detach()[:, None]
        return (n - target).norm(dim=-1).clamp_min(1e-6).mean()


def manhattan_prior(cfg, scene, device: torch.device) -> tuple[ManhattanPrior, str]:
    """The prior with the axes `loss.manhattan_axes` asks for, and the run header's line on them."""
    from ..scene.vanishing import line_frame

    train = [scene.frames[i] for i in scene.split_indices("train")]
    up = -np.array([f.camera.c2w[:3, 1] for f in train]).mean(0)  # OpenCV axes: y points down
    if cfg.loss.manhattan_axes == "lines":
        lf = line_frame(scene.root, train, up, seed=cfg.train.seed)
        if lf is not None:
            return ManhattanPrior(device, axes=lf.axes), (
                f"axes from {lf.segments:,} line segments of the photos ({'/'.join(map(str, lf.support))} along "
                f"each), fixed; the vertical is {lf.tilt_deg:.1f} deg from the cameras' mean up")
        note = "the photos' lines do not fix a frame: axes from the cameras' up, refined from the rendered normals"
    else:
        note = "axes from the cameras' up, refined from the rendered normals"
    return ManhattanPrior(device, up=up), note
