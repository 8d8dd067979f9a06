"""A point reference (fused depth scan) scores precision only where it has points."""

from __future__ import annotations

import numpy as np
import trimesh

from neudon_core.evaluate.point_reference import covered_mask, evaluate_point_reference
from neudon_core.evaluate.surfaces import Surface


def _surface(mesh: trimesh.Trimesh, name: str) -> Surface:
    return Surface(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64), name)


def test_covered_mask_is_the_dilated_occupancy():
    ref = np.random.default_rng(0).random((2000, 3)) * [1.0, 1.0, 0.0]
    pts = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 0.06], [0.5, 0.5, 0.2], [2.0, 2.0, 0.0]])
    assert covered_mask(pts, ref, 0.05).tolist() == [True, True, False, False]


def test_unseen_geometry_is_cut_but_a_bulge_counts():
    rng = np.random.default_rng(0)
    ref = Surface(np.c_[rng.random((20000, 2)) - 0.5, np.zeros(20000)], None, "scan")
    wall = trimesh.creation.box((1.0, 1.0, 0.001))
    floater = trimesh.creation.box((0.2, 0.2, 0.001)).apply_translation((0, 0, 0.5))  # space the scan never saw
    clean = evaluate_point_reference(_surface(wall, "wall"), ref, 0.01, 50_000)
    with_floater = evaluate_point_reference(_surface(trimesh.util.concatenate([wall, floater]), "w+f"), ref, 0.01, 50_000)
    assert with_floater.info["kept_pred"] < 0.99 and abs(with_floater.precision - clean.precision) < 0.02
    bulge = evaluate_point_reference(_surface(wall.copy().apply_translation((0, 0, 0.03)), "bulge"), ref, 0.01, 50_000)
    assert bulge.info["kept_pred"] > 0.99 and bulge.precision < 0.05  # 3 cm off: kept, and wrong
