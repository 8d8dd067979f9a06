"""Sparsification analysis of the SDF uncertainty (paper sec. 4.5).

Per vertex v of the reconstruction: error e(v) = distance to the closest point of the GT surface, and the
predicted SDF variance beta_f^2(v). Vertices are removed in order of decreasing variance ("uncertainty"),
decreasing error ("oracle", the best any ranking can do) or at random; after removing a fraction the MAE
of the kept vertices is recorded. Curves are normalised by the MAE of all vertices (so they start at 1
and AUSE is comparable across scenes, as in the paper's table); AUSE = area between the uncertainty and
oracle curves over the removed fraction in [0, 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from .surfaces import Surface


@dataclass
class SparsificationResult:
    fractions: np.ndarray  # removed fraction, 0 .. (steps-1)/steps
    oracle: np.ndarray  # normalised MAE of kept vertices, removing by error
    random: np.ndarray  # ... removing in a seeded random order
    uncertainty: np.ndarray  # ... removing by SDF variance
    ause: float  # area between uncertainty and oracle (normalised curves)
    ause_random: float  # the same for random removal: the "no information" reference
    mae: float  # MAE of all vertices (the normalisation, in evaluation units)
    n_vertices: int = 0

    @property
    def ause_raw(self) -> float:
        """AUSE in evaluation units (un-normalised curves)."""
        return self.ause * self.mae

    def to_dict(self) -> dict[str, Any]:
        return {
            "ause": self.ause,
            "ause_random": self.ause_random,
            "ause_raw": self.ause_raw,
            "mae": self.mae,
            "n_vertices": self.n_vertices,
            "fractions": self.fractions.tolist(),
            "oracle": self.oracle.tolist(),
            "random": self.random.tolist(),
            "uncertainty": self.uncertainty.tolist(),
        }


def kept_mae_curve(errors: np.ndarray, order_remove_first: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """MAE of the vertices kept after removing the first `fraction` of `order_remove_first`."""
    n = len(errors)
    kept_first = errors[order_remove_first[::-1]]  # the vertices removed last come first
    csum = np.cumsum(kept_first)
    k = np.maximum(n - np.round(fractions * n).astype(np.int64), 1)
    return csum[k - 1] / k


def sparsification_curves(errors: np.ndarray, uncertainty: np.ndarray, steps: int = 100, seed: int = 0) -> SparsificationResult:
    """Curves and AUSE from per-vertex errors and uncertainties (any monotone uncertainty works)."""
    e = np.abs(np.asarray(errors, dtype=np.float64)).ravel()
    u = np.asarray(uncertainty, dtype=np.float64).ravel()
    if len(e) != len(u):
        raise InputError(f"sparsification: {len(e)} errors but {len(u)} uncertainty values")
    if len(e) < 2:
        raise InputError("sparsification: need at least two vertices")
    if not (np.isfinite(e).all() and np.isfinite(u).all()):
        raise InputError("sparsification: errors or uncertainties contain NaN / infinite values")
    fr = np.arange(steps) / steps
    # Stable sorts with the index as tie-break make the curves reproducible.
    by_unc = np.argsort(-u, kind="stable")
    by_err = np.argsort(-e, kind="stable")
    rnd = np.random.default_rng(seed).permutation(len(e))
    mae = float(e.mean())
    norm = mae if mae > 0 else 1.0
    orc = kept_mae_curve(e, by_err, fr) / norm
    unc = kept_mae_curve(e, by_unc, fr) / norm
    ran = kept_mae_curve(e, rnd, fr) / norm
    # Area over [0, 1): left Riemann sum on the uniform grid of removed fractions.
    ause = float(np.sum(unc - orc) / steps)
    ause_random = float(np.sum(ran - orc) / steps)
    return SparsificationResult(fr, orc, ran, unc, ause, ause_random, mae, len(e))


def distances_to_surface(points: np.ndarray, gt: Surface) -> np.ndarray:
    """Closest-point distance to the GT: exact point-to-triangle for meshes, nearest point for clouds."""
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if gt.is_mesh:
        import open3d as o3d

        from ..raycast import raycasting_scene

        return raycasting_scene(gt.vertices, gt.faces).compute_distance(o3d.core.Tensor(pts)).numpy().astype(np.float64)
    from .metrics import nearest_distances

    return nearest_distances(points, gt.vertices)


def sparsification(vertices: np.ndarray, variance: np.ndarray, gt: Surface, steps: int = 100, seed: int = 0) -> SparsificationResult:
    """Sec. 4.5 on a reconstruction's vertices: e(v) = distance to the GT surface vs beta_f^2(v)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    variance = np.asarray(variance, dtype=np.float64).ravel()
    if len(vertices) != len(variance):
        raise InputError(f"sparsification: {len(vertices)} vertices but {len(variance)} sdf_variance values")
    return sparsification_curves(distances_to_surface(vertices, gt), variance, steps, seed)
