"""Ray casting of triangle meshes (open3d's BVH), and pixel-grid rays of a scene camera.

Shared by the ScanNet++ culling, the sparsification distances and the mesher's hidden-shell test, so the
camera convention (OpenCV axes, pixel centres at +0.5) lives in one place.
"""

from __future__ import annotations

import numpy as np


def raycasting_scene(vertices: np.ndarray, faces: np.ndarray):
    """An open3d RaycastingScene holding one triangle mesh."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)),
    )
    return scene


def camera_grid_rays(cam, scale: float) -> tuple[np.ndarray, tuple[int, int]]:
    """(N, 6) float32 rays (origin, direction with unit z in camera axes, so t_hit is the z-depth) through
    the pixel centres of the camera's image resized by `scale`, row-major; and that grid's (h, w)."""
    w, h = max(1, int(round(cam.width * scale))), max(1, int(round(cam.height * scale)))
    sx, sy = w / cam.width, h / cam.height
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d_cam = np.stack([(u / sx - cam.cx) / cam.fx, (v / sy - cam.cy) / cam.fy, np.ones_like(u)], -1)
    R, c = np.asarray(cam.c2w)[:3, :3], np.asarray(cam.c2w)[:3, 3]
    d = d_cam.reshape(-1, 3) @ R.T
    return np.concatenate([np.broadcast_to(c, d.shape), d], 1).astype(np.float32), (h, w)
