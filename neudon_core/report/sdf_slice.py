"""A slice through a trained SDF: the field on an axis-aligned plane, its zero level, and the ground truth.

Why: a wall that bulges or a floor that is missing reads at once in a slice (the zero contour is off the
GT line, or the field never changes sign there), where a mesh render only shows that something is off.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_with

AXES = ("x", "y", "z")


def slice_grid(axis: str, at: float, res: int, extent: float = 1.0) -> tuple[np.ndarray, tuple[int, int]]:
    """(res*res, 3) normalised points on the plane `axis = at`, covering [-extent, extent]^2."""
    k = AXES.index(axis)
    u = np.linspace(-extent, extent, res)
    a, b = np.meshgrid(u, u, indexing="xy")
    pts = np.zeros((res * res, 3))
    other = [i for i in range(3) if i != k]
    pts[:, other[0]], pts[:, other[1]], pts[:, k] = a.ravel(), b.ravel(), at
    return pts, (k, *other)


def gt_near_plane(scene, axis: str, at: float, band: float) -> np.ndarray | None:
    """GT points within `band` of the plane, in normalised coordinates (mesh vertices and face samples, or
    a reference point cloud's points)."""
    path = scene.gt_mesh_path()
    if path is None or not Path(path).is_file():
        return None
    from ..evaluate.surfaces import load_surface

    s = load_surface(path, "reference")
    pts = np.asarray(s.vertices, dtype=np.float64)
    if s.faces is not None and len(s.faces):
        import trimesh

        pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(s.vertices, s.faces, process=False), 400_000, seed=0)
    p = scene.normalization.to_normalized(pts)
    return p[np.abs(p[:, AXES.index(axis)] - at) < band]


def save_sdf_slice(surface, scene, out: str | Path, axis: str = "z", at: float = 0.0, res: int = 384,
                   clip: float = 0.1, title: str = "") -> Path:
    """Write a PNG: the SDF on the plane (clipped to +-clip, normalised units), its zero level (black), the
    GT near the plane (white dots) and the camera centres near it (triangles)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    import torch

    if axis not in AXES:
        raise ValueError(f"axis must be one of {', '.join(AXES)}")
    pts, (k, i, j) = slice_grid(axis, at, res)
    f = surface.sdf(torch.from_numpy(pts).float()).cpu().numpy().reshape(res, res)
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=110)
    im = ax.imshow(np.clip(f, -clip, clip), origin="lower", extent=(-1, 1, -1, 1), cmap="coolwarm_r",
                   vmin=-clip, vmax=clip)
    ax.contour(np.linspace(-1, 1, res), np.linspace(-1, 1, res), f, levels=[0.0], colors="k", linewidths=1.2)
    gt = gt_near_plane(scene, axis, at, 2.0 / res)
    if gt is not None and len(gt):
        ax.scatter(gt[:, i], gt[:, j], s=0.6, c="white", edgecolors="none", label="ground truth")
    cams = scene.normalization.to_normalized(scene.camera_centers())
    near = np.abs(cams[:, k] - at) < 0.1
    if near.any():
        ax.scatter(cams[near, i], cams[near, j], marker="^", s=14, c="gold", edgecolors="k", linewidths=0.4,
                   label="cameras")
    ax.set_xlabel(AXES[i])
    ax.set_ylabel(AXES[j])
    ax.set_title(title or f"SDF at {axis} = {at:+.2f} (normalised); black: zero level", fontsize=9)
    if (gt is not None and len(gt)) or near.any():
        ax.legend(loc="upper right", fontsize=7, markerscale=4)
    fig.colorbar(im, ax=ax, fraction=0.046, label=f"SDF (clipped to +-{clip:g})")
    fig.tight_layout()
    out = Path(out)
    write_with(out, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)
    return out
