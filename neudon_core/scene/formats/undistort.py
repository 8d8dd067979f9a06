"""Lens undistortion to a pinhole camera, through COLMAP's undistorter (pycolmap).

Why COLMAP's: it picks the new pinhole camera (size, principal point) the same way `prepare` does for SfM
output, so a transforms.json with k1 k2 p1 p2 and a COLMAP model of the same capture give the same images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import InputError

# COLMAP parameter order per model (https://colmap.github.io/cameras.html).
_MODELS = {
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
    "FULL_OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"),
    "OPENCV_FISHEYE": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
}


@dataclass
class Lens:
    """A camera with distortion, in the transforms.json vocabulary (pixels, centre-of-pixel at +0.5)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "OPENCV"  # OPENCV, FULL_OPENCV (k3 used) or OPENCV_FISHEYE
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def distorted(self) -> bool:
        return any(abs(v) > 0 for v in (self.k1, self.k2, self.k3, self.k4, self.p1, self.p2))

    def colmap_camera(self):
        import pycolmap

        model = self.model
        if model == "OPENCV" and (self.k3 or self.k4):
            model = "FULL_OPENCV"
        if model not in _MODELS:
            raise InputError(f"unsupported camera model {self.model!r} (expected one of {', '.join(_MODELS)})")
        vals = {**self.__dict__, "k5": 0.0, "k6": 0.0}
        params = [float(vals[k]) for k in _MODELS[model]]
        return pycolmap.Camera(model=model, width=int(self.width), height=int(self.height), params=params)


def _options():
    import pycolmap

    return pycolmap.UndistortCameraOptions()


def undistorted_pinhole(lens: Lens) -> tuple[int, int, float, float, float, float]:
    """(width, height, fx, fy, cx, cy) of the pinhole camera the undistorted images will have."""
    if not lens.distorted:
        return lens.width, lens.height, lens.fx, lens.fy, lens.cx, lens.cy
    import pycolmap

    cam = pycolmap.undistort_camera(_options(), lens.colmap_camera())
    fx, fy, cx, cy = (float(v) for v in cam.params)
    return int(cam.width), int(cam.height), fx, fy, cx, cy


def undistort(img: np.ndarray, lens: Lens) -> np.ndarray:
    """Undistort a uint8 image (H,W), (H,W,3) or (H,W,4); returns it at `undistorted_pinhole(lens)` size."""
    if not lens.distorted:
        return img
    import pycolmap

    cam = lens.colmap_camera()
    img = np.ascontiguousarray(img)
    if img.ndim == 3 and img.shape[2] == 4:  # Bitmap holds grey or RGB: do the alpha channel separately
        rgb = undistort(img[..., :3], lens)
        a = undistort(img[..., 3], lens)
        return np.concatenate([rgb, a[..., None]], axis=2)
    bm, _ = pycolmap.undistort_image(_options(), pycolmap.Bitmap.from_array(img), cam)
    out = np.asarray(bm.to_array())
    return out[..., 0] if img.ndim == 2 and out.ndim == 3 else out


def undistort_depth(depth: np.ndarray, lens: Lens) -> np.ndarray:
    """A depth map through the same undistortion as its image, nearest-neighbour (interpolating depth
    across an occlusion edge invents surfaces); pixels mapping outside the source get 0 (no value)."""
    if not lens.distorted:
        return depth
    import cv2

    w, h, fx, fy, cx, cy = undistorted_pinhole(lens)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    x, y = (u - cx) / fx, (v - cy) / fy
    r2 = x * x + y * y
    if lens.model == "OPENCV_FISHEYE":
        r = np.sqrt(r2)
        th = np.arctan(r)
        thd = th * (1 + lens.k1 * th**2 + lens.k2 * th**4 + lens.k3 * th**6 + lens.k4 * th**8)
        s = np.where(r > 1e-12, thd / np.maximum(r, 1e-12), 1.0)
        xd, yd = x * s, y * s
    else:  # OPENCV / FULL_OPENCV (k3 radial, k4 in the rational denominator, as COLMAP has it)
        radial = (1 + lens.k1 * r2 + lens.k2 * r2**2 + lens.k3 * r2**3) / (1 + lens.k4 * r2)
        xd = x * radial + 2 * lens.p1 * x * y + lens.p2 * (r2 + 2 * x * x)
        yd = y * radial + lens.p1 * (r2 + 2 * y * y) + 2 * lens.p2 * x * y
    mx = (lens.fx * xd + lens.cx - 0.5).astype(np.float32)
    my = (lens.fy * yd + lens.cy - 0.5).astype(np.float32)
    return cv2.remap(np.asarray(depth, np.float32), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
