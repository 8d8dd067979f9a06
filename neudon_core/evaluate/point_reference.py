"""Scoring against a point reference (a fused depth scan such as icl_livingroom1's reference_points.ply).

A point reference only covers what its depth maps saw, so the two sides are cut differently:
- completeness / recall: every reference point (each was seen by >= 2 frames when it was fused);
- accuracy / precision: only the prediction's samples inside the region the reference covers, i.e. in a
  voxel of side `voxel` that holds a reference point or touches one (the reference's occupancy dilated by
  one voxel). A wall that bulges a few centimetres stays in and counts as error; geometry in space the
  scan never saw (behind the walls, outside the window) is left out, as ScanNet-style culling does.
The share of prediction samples kept is reported (`kept_pred`), so a cut that hides much is visible.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .metrics import GeometryMetrics, evaluate_points
from .surfaces import Surface, sample_points

COVER_VOXEL = 0.05  # normalised units (the unit cube holds the scene): ~6.6 cm on icl_livingroom1


def covered_mask(points: np.ndarray, reference: np.ndarray, voxel: float = COVER_VOXEL) -> np.ndarray:
    """True for points in a voxel holding, or 26-adjacent to one holding, a reference point."""
    occ = np.unique(np.floor(reference / voxel).astype(np.int64), axis=0)
    offs = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    dil = (occ[:, None, :] + offs[None]).reshape(-1, 3)
    cells = np.floor(points / voxel).astype(np.int64)
    lo = np.minimum(dil.min(0), cells.min(0))
    span = np.maximum(dil.max(0), cells.max(0)) - lo + 1
    enc = lambda a: ((a[:, 0] - lo[0]) * span[1] + (a[:, 1] - lo[1])) * span[2] + (a[:, 2] - lo[2])  # noqa: E731
    return np.isin(enc(cells), np.unique(enc(dil)))


def evaluate_point_reference(pred: Surface, reference: Surface, threshold: float, n_points: int | None = 200_000,
                             seed: int = 0, extra_thresholds: Sequence[float] = (), voxel: float = COVER_VOXEL) -> GeometryMetrics:
    pp = sample_points(pred, n_points, None, seed)
    ref = reference.vertices
    keep = covered_mask(pp, ref, voxel)
    m = evaluate_points(pp[keep], ref, threshold, extra_thresholds)
    m.info.update({"protocol": "point-reference", "pred": pred.name, "gt": reference.name, "seed": seed,
                   "kept_pred": float(keep.mean()), "cover_voxel": voxel, "reference_points": int(len(ref))})
    return m
