"""Geometry evaluation: metrics on two surfaces, the T&T and ScanNet++ protocols, uncertainty sparsification.

Only surfaces go in (meshes or point clouds); nothing here imports training code.
"""

from .metrics import GeometryMetrics, evaluate_points, evaluate_surfaces, metrics_from_distances
from .report import write_report
from .sparsification import SparsificationResult, sparsification, sparsification_curves
from .surfaces import Surface, check_surface, load_surface, sample_points

__all__ = [
    "GeometryMetrics",
    "SparsificationResult",
    "Surface",
    "check_surface",
    "evaluate_points",
    "evaluate_surfaces",
    "load_surface",
    "metrics_from_distances",
    "sample_points",
    "sparsification",
    "sparsification_curves",
    "write_report",
]
