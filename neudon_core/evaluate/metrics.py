"""Geometry metrics between two surfaces (METHOD.md, "Meshes and metrics").

Accuracy = mean pred->GT nearest distance, Completeness = mean GT->pred, Chamfer = (Acc + Comp) / 2,
Precision / Recall = share of pred->GT / GT->pred distances strictly below the threshold (the T&T
toolbox uses `<`), F1 = 2PR / (P + R). Curves of P / R / F1 against the threshold go from 0 to
`curve_stretch` x threshold like the T&T plots. Nearest neighbours come from open3d's KD-tree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import InputError
from ..progress import console
from .surfaces import Surface, sample_points


@dataclass
class PRF:
    threshold: float
    precision: float
    recall: float
    f1: float


@dataclass
class Curves:
    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    f1: np.ndarray

    def to_dict(self) -> dict[str, list[float]]:
        return {k: np.asarray(getattr(self, k), dtype=float).tolist() for k in ("thresholds", "precision", "recall", "f1")}


@dataclass
class GeometryMetrics:
    """Metrics at a primary `threshold`, P/R/F1 at every requested threshold, and the curves.

    `points_*` / `dist_*` keep the evaluated samples and their nearest distances (for the coloured PLYs);
    they are not part of `to_dict()`.
    """

    acc: float
    comp: float
    chamfer: float
    precision: float
    recall: float
    f1: float
    threshold: float
    curves: Curves
    at: list[PRF] = field(default_factory=list)
    n_pred: int = 0
    n_gt: int = 0
    info: dict[str, Any] = field(default_factory=dict)  # protocol, frame, transforms, files ...
    points_pred: np.ndarray | None = field(default=None, repr=False)
    points_gt: np.ndarray | None = field(default=None, repr=False)
    dist_pred: np.ndarray | None = field(default=None, repr=False)
    dist_gt: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "accuracy": self.acc,
            "completeness": self.comp,
            "chamfer": self.chamfer,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "threshold": self.threshold,
            "at": [vars(p) for p in self.at],
            "n_pred_points": self.n_pred,
            "n_gt_points": self.n_gt,
            "info": self.info,
            "curves": self.curves.to_dict(),
        }


def check_threshold(t: float, what: str = "--threshold") -> float:
    if not (np.isfinite(t) and t > 0):
        raise InputError(f"{what}: the threshold must be a positive distance, got {t}")
    return float(t)


def nearest_distances(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """For each point of `src` the distance to its nearest neighbour in `dst` (open3d KD-tree)."""
    import open3d as o3d

    a = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(src, dtype=np.float64)))
    b = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(dst, dtype=np.float64)))
    return np.asarray(a.compute_point_cloud_distance(b), dtype=np.float64)


def share_below(sorted_d: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Fraction of (sorted) distances strictly below t."""
    if len(sorted_d) == 0:
        return np.zeros_like(np.asarray(t, dtype=float))
    return np.searchsorted(sorted_d, t, side="left") / len(sorted_d)


def f1_score(p: np.ndarray | float, r: np.ndarray | float) -> np.ndarray:
    p, r = np.asarray(p, dtype=float), np.asarray(r, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(p + r > 0, 2 * p * r / (p + r), 0.0)


def metrics_from_distances(
    dist_pred: np.ndarray,
    dist_gt: np.ndarray,
    threshold: float,
    extra_thresholds: Sequence[float] = (),
    curve_stretch: float = 5.0,
    curve_steps: int = 100,
) -> GeometryMetrics:
    """All metrics from the two one-sided distance sets (pred->GT and GT->pred)."""
    threshold = check_threshold(threshold)
    for t in extra_thresholds:
        check_threshold(t)
    dp, dg = np.sort(np.asarray(dist_pred, dtype=float)), np.sort(np.asarray(dist_gt, dtype=float))
    if len(dp) == 0 or len(dg) == 0:
        raise InputError("no points left to evaluate (one side is empty after sampling / cropping)")
    acc, comp = float(dp.mean()), float(dg.mean())
    ts = threshold * curve_stretch * np.arange(1, curve_steps + 1) / curve_steps
    pc, rc = share_below(dp, ts), share_below(dg, ts)
    curves = Curves(ts, pc, rc, f1_score(pc, rc))
    at = []
    for t in sorted({threshold, *map(float, extra_thresholds)}):
        p, r = float(share_below(dp, t)), float(share_below(dg, t))
        at.append(PRF(t, p, r, float(f1_score(p, r))))
    main = next(a for a in at if a.threshold == threshold)
    return GeometryMetrics(
        acc=acc,
        comp=comp,
        chamfer=(acc + comp) / 2,
        precision=main.precision,
        recall=main.recall,
        f1=main.f1,
        threshold=threshold,
        curves=curves,
        at=at,
        n_pred=len(dp),
        n_gt=len(dg),
    )


def evaluate_points(
    pred_pts: np.ndarray,
    gt_pts: np.ndarray,
    threshold: float,
    extra_thresholds: Sequence[float] = (),
    warn_frames: bool = True,
) -> GeometryMetrics:
    """Metrics between two point sets already in the same frame."""
    if len(pred_pts) == 0 or len(gt_pts) == 0:
        raise InputError("no points left to evaluate (one side is empty)")
    d_pred = nearest_distances(pred_pts, gt_pts)
    d_gt = nearest_distances(gt_pts, pred_pts)
    m = metrics_from_distances(d_pred, d_gt, threshold, extra_thresholds)
    m.points_pred, m.points_gt, m.dist_pred, m.dist_gt = pred_pts, gt_pts, d_pred, d_gt
    if warn_frames:
        warn_if_frames_differ(m)
    return m


def evaluate_surfaces(
    pred: Surface,
    gt: Surface,
    threshold: float,
    n_points: int | None = None,
    density: float | None = None,
    seed: int = 0,
    extra_thresholds: Sequence[float] = (),
    warn_frames: bool = True,
) -> GeometryMetrics:
    """Sample both surfaces (meshes by area with `seed`, point clouds as they are) and compute the metrics."""
    check_threshold(threshold)
    pp = sample_points(pred, n_points, density, seed)
    gp = sample_points(gt, n_points, density, seed)  # same seed: identical surfaces give identical samples
    m = evaluate_points(pp, gp, threshold, extra_thresholds, warn_frames)
    m.info.update({"pred": pred.name, "gt": gt.name, "seed": seed})
    return m


SIZE_RATIO = 5.0  # bounding-box diagonals further apart than this: not one object in one frame


def frames_look_mismatched(m: GeometryMetrics) -> str | None:
    """A reason string when the GT lies far from the prediction (most likely different frames)."""
    if m.points_gt is None or m.dist_pred is None:
        return None
    diag = float(np.linalg.norm(m.points_gt.max(0) - m.points_gt.min(0))) or 1.0
    if m.points_pred is not None and len(m.points_pred) > 1:
        ratio = float(np.linalg.norm(m.points_pred.max(0) - m.points_pred.min(0))) / diag
        if ratio > SIZE_RATIO or ratio < 1.0 / SIZE_RATIO:  # e.g. a normalised-frame mesh against a world GT
            return (f"the mesh is {ratio:.3g}x the size of the ground truth: the two are probably in different "
                    "frames or units")
    med = float(np.median(m.dist_pred))
    if med > 0.1 * diag and med > 10 * m.threshold:
        return (
            f"the ground truth is far from the mesh (median distance {med:.4g}, {100 * med / diag:.0f}% of the GT size): "
            "the two are probably in different frames and the alignment is likely wrong"
        )
    return None


def warn_if_frames_differ(m: GeometryMetrics) -> None:
    reason = frames_look_mismatched(m)
    if reason:
        m.info["warning"] = reason
        console.print(f"[yellow]warning:[/] {reason}", highlight=False, soft_wrap=True)
