"""How far the trained zero level set is from the truth, without marching cubes: |f| at GT surface points.

Why: the mesh metrics mix the SDF's error with meshing resolution; |f(x)| at points sampled on the GT
surface (normalised frame) is the field's own geometric error and needs no mesh (issue 5's quality check).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError


@dataclass
class SdfOnGt:
    n_points: int
    mean_abs: float
    median_abs: float
    p90_abs: float
    bounding_radius: float  # max |x| of the GT vertices, normalised frame
    mean_abs_pct_radius: float


def sdf_on_gt(run_dir: str | Path, n_points: int = 10_000, seed: int = 0, device: str | None = None) -> SdfOnGt:
    import trimesh

    from ..synthetic.scenes import load_gt_mesh
    from ..checkpoint import load_surface_field

    surface, scene = load_surface_field(run_dir, device)
    gt_path = scene.gt_mesh_path()
    if gt_path is None:
        raise InputError(f"{run_dir}: the run's scene has no gt_mesh")
    gt = load_gt_mesh(gt_path)
    pts, _ = trimesh.sample.sample_surface(gt, n_points, seed=seed)
    norm = scene.normalization
    xn = norm.to_normalized(np.asarray(pts, dtype=np.float64))
    radius = float(np.linalg.norm(norm.to_normalized(np.asarray(gt.vertices, dtype=np.float64)), axis=1).max())
    with torch.no_grad():
        f = surface.sdf(torch.as_tensor(xn, dtype=torch.float32)).abs().cpu().numpy().astype(np.float64)
    if not np.isfinite(f).all():
        raise InputError(f"{run_dir}: the SDF is not finite at {int((~np.isfinite(f)).sum())} GT points")
    m = float(f.mean())
    return SdfOnGt(n_points, m, float(np.median(f)), float(np.quantile(f, 0.9)), radius, 100.0 * m / radius)
