"""Pictures of a mesh with per-vertex colours (e.g. error-coloured), rendered on the CPU.

Why ray casting: open3d's offscreen renderer needs EGL/OSMesa, which CPU machines often lack; open3d's
RaycastingScene needs nothing and gives triangle ids + barycentrics, enough for colour interpolation and
simple headlight shading.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def look_at_c2w(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Camera-to-world (OpenCV axes: z forward, y down) looking from `eye` at `target`."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-8:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def render_vertex_colors(
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray,
    c2w: np.ndarray,
    width: int = 512,
    height: int = 512,
    fov_deg: float = 40.0,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> np.ndarray:
    """HxWx3 float image: barycentric vertex colours times headlight Lambert shading (0.35 ambient)."""
    import open3d as o3d

    v = np.ascontiguousarray(vertices, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.uint32)
    col = np.asarray(colors, dtype=np.float32)
    if col.max(initial=0.0) > 1.0:
        col = col / 255.0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
    fpx = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    j, i = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    d_cam = np.stack([(i + 0.5 - width / 2) / fpx, (j + 0.5 - height / 2) / fpx, np.ones_like(i, float)], -1)
    d = d_cam.reshape(-1, 3) @ c2w[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(c2w[:3, 3], d.shape)
    rays = o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))
    ans = scene.cast_rays(rays)
    tid = ans["primitive_ids"].numpy().astype(np.int64)
    uv = ans["primitive_uvs"].numpy()
    nrm = ans["primitive_normals"].numpy()
    hit = tid != np.iinfo(np.uint32).max
    img = np.tile(np.asarray(background, np.float32), (d.shape[0], 1))
    if hit.any():
        tri = f[tid[hit]].astype(np.int64)
        w = np.stack([1.0 - uv[hit, 0] - uv[hit, 1], uv[hit, 0], uv[hit, 1]], 1)[..., None]
        c = (col[tri] * w).sum(1)
        shade = np.abs((nrm[hit] * d[hit]).sum(1, keepdims=True))
        img[hit] = c * (0.35 + 0.65 * shade)
    return img.reshape(height, width, 3)


def orbit_views(vertices: np.ndarray, n: int = 2, elevation_deg: float = 25.0, distance: float = 2.6) -> list[np.ndarray]:
    """`n` cameras around the mesh's bounding-box centre, at `distance` x its bounding radius."""
    lo, hi = vertices.min(0), vertices.max(0)
    c = (lo + hi) / 2
    r = np.linalg.norm(hi - lo) / 2
    out = []
    for k in range(n):
        az = np.radians(35.0 + 360.0 * k / n)
        el = np.radians(elevation_deg)
        eye = c + distance * r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append(look_at_c2w(eye, c))
    return out


def save_snapshots(vertices, faces, colors, out_prefix: str | Path, n_views: int = 2, size: int = 512) -> list[Path]:
    """Write `<prefix>_view<k>.png` for `n_views` orbit views; returns the paths."""
    from ..scene.images import write_image

    paths = []
    for k, c2w in enumerate(orbit_views(np.asarray(vertices), n_views)):
        img = render_vertex_colors(vertices, faces, colors, c2w, size, size)
        paths.append(write_image(Path(f"{out_prefix}_view{k}.png"), img))
    return paths
