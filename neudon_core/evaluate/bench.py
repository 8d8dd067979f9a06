"""`neudon bench eval`: what an evaluation costs, as ratios measured in the same run.

Nearest-neighbour queries dominate; we time open3d's KD-tree (what the metrics use) against scipy's
cKDTree on the same points, plus the full `evaluate_surfaces` (sampling included) on a sphere.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from rich.table import Table

from ..atomic import write_json
from ..progress import make_progress
from .metrics import evaluate_surfaces, nearest_distances
from .surfaces import Surface


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run_bench(sizes: Sequence[int], repeats: int = 3, out: str | Path | None = None) -> list[dict[str, Any]]:
    import trimesh
    from scipy.spatial import cKDTree

    m = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    a = Surface(np.asarray(m.vertices), np.asarray(m.faces))
    b = Surface(np.asarray(m.vertices) * 1.01, np.asarray(m.faces))
    rows = []
    with make_progress() as prog:
        task = prog.add_task("bench eval", total=len(sizes), status="")
        for n in sizes:
            rng = np.random.default_rng(0)
            p, q = rng.random((n, 3)), rng.random((n, 3))
            t_o3d = _best(lambda: (nearest_distances(p, q), nearest_distances(q, p)), repeats)
            t_sp = _best(lambda: (cKDTree(q).query(p)[0], cKDTree(p).query(q)[0]), repeats)
            d_o3d = nearest_distances(p, q)
            d_sp = cKDTree(q).query(p)[0]
            t_full = _best(lambda: evaluate_surfaces(a, b, 0.01, n_points=n, warn_frames=False), repeats)
            rows.append(
                {
                    "points_per_side": n,
                    "open3d_nn_s": t_o3d,
                    "scipy_nn_s": t_sp,
                    "scipy_over_open3d": t_sp / t_o3d,
                    "max_abs_diff": float(np.abs(d_o3d - d_sp).max()),
                    "evaluate_surfaces_s": t_full,
                }
            )
            prog.update(task, advance=1, status=f"{n:,} pts")
    if out is not None:
        write_json(out, {"bench": "eval", "repeats": repeats, "rows": rows})
    return rows


def bench_table(rows: list[dict[str, Any]]) -> Table:
    t = Table(title="neudon bench eval (best of repeats, both directions)", title_justify="left")
    for c in ("points/side", "open3d NN s", "scipy NN s", "scipy/open3d", "max |diff|", "evaluate_surfaces s"):
        t.add_column(c, justify="right")
    for r in rows:
        t.add_row(
            f"{r['points_per_side']:,}",
            f"{r['open3d_nn_s']:.3f}",
            f"{r['scipy_nn_s']:.3f}",
            f"{r['scipy_over_open3d']:.2f}x",
            f"{r['max_abs_diff']:.1e}",
            f"{r['evaluate_surfaces_s']:.3f}",
        )
    return t
