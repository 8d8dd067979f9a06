"""Lens undistortion to a pinhole camera, through COLMAP's undistorter (pycolmap).

Why COLMAP's: it picks the new pinhole camera (size, principal point) the same way `prepare` does for SfM
output, so a transforms.json with k1 k2 p1 p2 and a COLMAP model of the same capture give the same images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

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
