"""The ScanNet++ protocol: meshes in the GT frame, culled to what the scene's cameras see, threshold 0.025.

Why culling: the laser-scan GT covers surfaces no photo shows, and a reconstruction invents geometry where
no camera looks; neither should count. A sampled point is kept when at least one camera sees it: inside
the image, in front of the camera, and not behind the surface that camera sees along its pixel (depth from
ray casting the same surface with open3d's RaycastingScene, within `depth_tol`). Both sides are culled
against their own surface, then compared as in `metrics.py`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..progress import make_progress
from ..raycast import camera_grid_rays, raycasting_scene
from ..scene.model import Camera
from .metrics import GeometryMetrics, check_threshold, evaluate_points
from .surfaces import Surface, sample_points


@dataclass
class ScannetppConfig:
    threshold: float = 0.025  # metres, the paper's (and MonoSDF's / NeuRIS's) F-score threshold
    n_points: int = 200_000  # sampled per side before culling
    depth_tol: float = 0.05  # metres a point may lie behind the rendered surface and still count as seen
    max_image_side: int = 320  # depth maps are cast at this size (the test is per pixel, not per ray)
    camera_stride: int = 1  # use every k-th camera


def render_depth(caster, cam: Camera, max_side: int) -> tuple[np.ndarray, float]:
    """z-depth map (inf where nothing is hit) at <= max_side pixels, and its scale w.r.t. the image."""
    import open3d as o3d

    s = min(1.0, max_side / max(cam.width, cam.height))
    rays, (h, w) = camera_grid_rays(cam, s)
    t = caster.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().reshape(h, w)
    return t, s


def visible_mask(points: np.ndarray, surf: Surface, cameras: Sequence[Camera], cfg: ScannetppConfig = ScannetppConfig(), label: str = "") -> np.ndarray:
    """True for points that at least one camera sees (frustum + occlusion against `surf`)."""
    if not surf.is_mesh:
        raise InputError(f"{surf.name}: the ScanNet++ protocol needs a triangle mesh (occlusion test), got a point cloud")
    caster = raycasting_scene(surf.vertices, surf.faces)
    seen = np.zeros(len(points), dtype=bool)
    cams = list(cameras)[:: max(1, cfg.camera_stride)]
    with make_progress(transient=True) as prog:
        task = prog.add_task(f"culling {label}".strip(), total=len(cams), status="")
        for cam in cams:
            todo = ~seen
            if todo.any():
                p = points[todo]
                uv, z = cam.project(p)
                ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
                if ok.any():
                    depth, s = render_depth(caster, cam, cfg.max_image_side)
                    ix = np.clip((uv[ok, 0] * s).astype(int), 0, depth.shape[1] - 1)
                    iy = np.clip((uv[ok, 1] * s).astype(int), 0, depth.shape[0] - 1)
                    vis = z[ok] <= depth[iy, ix] + cfg.depth_tol
                    idx = np.flatnonzero(todo)[np.flatnonzero(ok)[vis]]
                    seen[idx] = True
            prog.update(task, advance=1, status=f"{seen.mean():.0%} seen")
    return seen


def evaluate_scannetpp(
    pred: Surface,
    gt: Surface,
    cameras: Sequence[Camera],
    cfg: ScannetppConfig | None = None,
    seed: int = 0,
    extra_thresholds: Sequence[float] = (),
) -> GeometryMetrics:
    """Sample both meshes, cull each to the cameras' view, and compute the metrics at cfg.threshold."""
    cfg = cfg or ScannetppConfig()
    check_threshold(cfg.threshold)
    if not cameras:
        raise InputError("ScanNet++ protocol: the scene has no cameras to cull with")
    pp = sample_points(pred, cfg.n_points, None, seed)
    gp = sample_points(gt, cfg.n_points, None, seed)
    vp = visible_mask(pp, pred, cameras, cfg, "prediction")
    vg = visible_mask(gp, gt, cameras, cfg, "ground truth")
    if not vp.any() or not vg.any():
        which = "prediction" if not vp.any() else "ground truth"
        raise InputError(
            f"{(pred if not vp.any() else gt).name}: no camera sees any of the {which}: "
            "the mesh and the cameras are probably in different frames"
        )
    m = evaluate_points(pp[vp], gp[vg], cfg.threshold, extra_thresholds)
    m.info.update(
        {
            "protocol": "scannetpp",
            "pred": pred.name,
            "gt": gt.name,
            "seed": seed,
            "cameras": len(list(cameras)[:: max(1, cfg.camera_stride)]),
            "kept_pred": float(vp.mean()),
            "kept_gt": float(vg.mean()),
            "depth_tol": cfg.depth_tol,
        }
    )
    return m
