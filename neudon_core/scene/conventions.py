"""Camera conventions. Internally: OpenCV axes (x right, y down, z forward), camera-to-world 4x4.

Readers convert from their source's convention with these functions, so conversions live in one place.
"""

from __future__ import annotations

import numpy as np

# Flip y and z: OpenGL/Blender camera axes (x right, y up, camera looks along -z) <-> OpenCV axes.
_GL_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def opengl_to_opencv(c2w_gl: np.ndarray) -> np.ndarray:
    """Camera-to-world in OpenGL axes -> camera-to-world in OpenCV axes (same world frame)."""
    return np.asarray(c2w_gl, dtype=np.float64) @ _GL_CV


def opencv_to_opengl(c2w_cv: np.ndarray) -> np.ndarray:
    return np.asarray(c2w_cv, dtype=np.float64) @ _GL_CV


def w2c_to_c2w(w2c: np.ndarray) -> np.ndarray:
    """Invert a rigid world-to-camera transform (COLMAP's convention) exactly (R^T, -R^T t)."""
    w2c = np.asarray(w2c, dtype=np.float64)
    R, t = w2c[:3, :3], w2c[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


c2w_to_w2c = w2c_to_c2w  # the rigid inverse is its own inverse operation


def as_4x4(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    if m.shape == (4, 4):
        return m.copy()
    if m.shape == (3, 4):
        out = np.eye(4)
        out[:3] = m
        return out
    raise ValueError(f"expected a 3x4 or 4x4 matrix, got shape {m.shape}")
