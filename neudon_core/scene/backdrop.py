"""Whether a capture's photos show a plain backdrop (their borders one colour) or a real surrounding.

Both `prepare` (how large the object's region is) and `fit` (which background model it gets) ask this, so
it lives with the scene, not with training.
"""

from __future__ import annotations

import numpy as np

from .model import Scene

BORDER_FRAC = 0.03  # the image ring that must show the backdrop
PLAIN_TOL = 0.06  # |pixel - median| (max over RGB) for a border pixel to count as the backdrop
PLAIN_SHARE = 0.9  # share of border pixels within PLAIN_TOL for a plain backdrop


def border_pixels(img: np.ndarray, frac: float = BORDER_FRAC) -> np.ndarray:
    h, w = img.shape[:2]
    b = max(1, int(round(frac * min(h, w))))
    return np.concatenate([img[:b].reshape(-1, 3), img[-b:].reshape(-1, 3), img[:, :b].reshape(-1, 3),
                           img[:, -b:].reshape(-1, 3)])


def plain_backdrop(scene: Scene, max_images: int = 12) -> tuple[bool, np.ndarray, float]:
    """(plain?, median border colour, share of border pixels within PLAIN_TOL of it) over some train images."""
    idx = scene.split_indices("train")
    pick = [idx[int(round(i))] for i in np.linspace(0, len(idx) - 1, min(max_images, len(idx)))]
    px = np.concatenate([border_pixels(scene.load_image(i)) for i in pick])
    med = np.median(px, axis=0)
    share = float((np.abs(px - med).max(axis=1) <= PLAIN_TOL).mean())
    return share >= PLAIN_SHARE, med, share
