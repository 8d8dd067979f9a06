"""A mesh seen from a scene camera, normals shaded, next to that camera's photo: how users judge a capture.

Ray casting with open3d (no EGL needed, as in `snapshots`); the camera is the scene's pinhole camera, so the
render lines up pixel for pixel with the photo when the reconstruction is right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def cast_camera(vertices: np.ndarray, faces: np.ndarray, cam, width: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """-> (HxWx3 world normals facing the camera, HxW hit mask) of a world-frame mesh seen by `cam`."""
    import open3d as o3d

    s = 1.0 if width is None else width / cam.width
    w, h = int(round(cam.width * s)), int(round(cam.height * s))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    j, i = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    d_cam = np.stack([((i + 0.5) / s - cam.cx) / cam.fx, ((j + 0.5) / s - cam.cy) / cam.fy, np.ones_like(i, float)], -1)
    c2w = np.asarray(cam.c2w, np.float64)
    d = d_cam.reshape(-1, 3) @ c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(c2w[:3, 3], d.shape)
    ans = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32)))
    hit = np.isfinite(ans["t_hit"].numpy())
    n = ans["primitive_normals"].numpy().astype(np.float64)
    n *= -np.sign((n * d).sum(1, keepdims=True) + 1e-12)  # face the camera
    n[~hit] = 0.0
    return n.reshape(h, w, 3), hit.reshape(h, w)


def shade_normals(normals: np.ndarray, hit: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Normals in camera axes as colours (x right = red, y up = green, toward the camera = blue); white where empty."""
    nc = normals.reshape(-1, 3) @ np.asarray(c2w)[:3, :3]  # world -> camera (rotation transpose on the right)
    rgb = np.clip(nc * np.array([0.5, -0.5, -0.5]) + 0.5, 0, 1).reshape(normals.shape)
    rgb[~hit] = 1.0
    return rgb


def save_mesh_beside_photo(vertices, faces, cam, photo: np.ndarray, path: str | Path, title: str = "",
                           width: int = 480) -> Path:
    """PNG: the held-out photo | the mesh from the same camera (normal colours)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..atomic import write_with
    from ..scene.images import resize_area

    n, hit = cast_camera(vertices, faces, cam, width)
    render = shade_normals(n, hit, cam.c2w)
    photo = resize_area(np.asarray(photo, np.float32), render.shape[1], render.shape[0])
    h, w = render.shape[:2]
    # at least 6 inches wide, so a portrait capture's title fits
    fig, axes = plt.subplots(1, 2, figsize=(max(6.0, 2 * 3.2 * w / max(h, w)), 3.2 * h / max(h, w) + 0.4), dpi=110)
    for ax, img, t in ((axes[0], photo, "held-out photo"), (axes[1], render, f"mesh ({hit.mean():.0%} of pixels hit)")):
        ax.imshow(np.clip(img, 0, 1))
        ax.set_title(t, fontsize=8)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_with(out, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
    return out
