"""Everything `neudon eval` leaves in its output folder, and the rich summary tables.

out_dir/metrics.json        all numbers (metrics, P/R/F1 per threshold, curves, protocol info)
out_dir/prf.png             precision / recall / F1 against the threshold
out_dir/precision.ply       evaluated prediction points coloured by distance to the GT (capped at 3 x tau)
out_dir/recall.ply          evaluated GT points coloured by distance to the prediction
out_dir/sparsification.png  (with --uncertainty) oracle / random / uncertainty curves
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from ..atomic import write_json, write_with
from .metrics import GeometryMetrics
from .plots import error_colors, plot_prf, plot_sparsification
from .sparsification import SparsificationResult

METRICS_JSON = "metrics.json"
PRF_PNG = "prf.png"
PRECISION_PLY = "precision.ply"
RECALL_PLY = "recall.ply"
SPARSIFICATION_PNG = "sparsification.png"
ERROR_CAP = 3.0  # colour scale ends at 3 x threshold, like the T&T toolbox


def write_colored_points(path: str | Path, points: np.ndarray, dist: np.ndarray, cap: float) -> Path:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pcd.colors = o3d.utility.Vector3dVector(error_colors(dist, cap))
    return write_with(path, lambda p: o3d.io.write_point_cloud(str(p), pcd, write_ascii=False))


WRITTEN_BY = "neudon eval"
OUTPUTS = (METRICS_JSON, PRF_PNG, PRECISION_PLY, RECALL_PLY, SPARSIFICATION_PNG)


def check_report_dir(out_dir: str | Path, force: bool = False) -> None:
    """Before the work: a report replaces only files an earlier neudon eval wrote there (or `force`)."""
    import json

    from ..errors import InputError

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    present = [n for n in OUTPUTS if (out / n).exists()]
    if not present or force:
        return
    try:
        ours = json.loads((out / METRICS_JSON).read_text()).get("written_by") == WRITTEN_BY
    except (OSError, ValueError, AttributeError):
        ours = False
    if not ours:
        raise InputError(f"{out}: holds {', '.join(present)} that neudon eval did not write; refusing to overwrite "
                         "(pass --force, or choose another -o)")


def write_report(
    metrics: GeometryMetrics,
    out_dir: str | Path,
    sparsification: SparsificationResult | None = None,
    plys: bool = True,
    extra: dict[str, Any] | None = None,
) -> dict[str, Path]:
    """Write metrics.json, the PNG plots and the error-coloured PLYs; return the written paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    doc: dict[str, Any] = {"written_by": WRITTEN_BY, "geometry": metrics.to_dict()}
    if sparsification is not None:
        doc["sparsification"] = sparsification.to_dict()
    if extra:
        doc.update(extra)
    written["metrics"] = write_json(out / METRICS_JSON, doc)
    written["prf"] = plot_prf(metrics, out / PRF_PNG)
    if plys and metrics.points_pred is not None and metrics.dist_pred is not None:
        cap = ERROR_CAP * metrics.threshold
        written["precision_ply"] = write_colored_points(out / PRECISION_PLY, metrics.points_pred, metrics.dist_pred, cap)
        written["recall_ply"] = write_colored_points(out / RECALL_PLY, metrics.points_gt, metrics.dist_gt, cap)
    if sparsification is not None:
        written["sparsification"] = plot_sparsification(sparsification, out / SPARSIFICATION_PNG)
    return written


def metrics_table(m: GeometryMetrics, title: str = "Geometry") -> Table:
    t = Table(title=title, title_justify="left")
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_row("accuracy (pred -> GT)", f"{m.acc:.5f}")
    t.add_row("completeness (GT -> pred)", f"{m.comp:.5f}")
    t.add_row("chamfer", f"{m.chamfer:.5f}")
    for a in m.at:
        t.add_row(f"precision @ {a.threshold:g}", f"{a.precision:.4f}")
        t.add_row(f"recall @ {a.threshold:g}", f"{a.recall:.4f}")
        t.add_row(f"[bold]F1 @ {a.threshold:g}[/]", f"[bold]{a.f1:.4f}[/]")
    t.add_row("points (pred / GT)", f"{m.n_pred:,} / {m.n_gt:,}")
    return t


def sparsification_table(r: SparsificationResult) -> Table:
    t = Table(title="Uncertainty (sparsification)", title_justify="left")
    t.add_column("metric")
    t.add_column("value", justify="right")
    t.add_row("vertices", f"{r.n_vertices:,}")
    t.add_row("MAE (all vertices)", f"{r.mae:.5f}")
    t.add_row("[bold]AUSE (by SDF variance)[/]", f"[bold]{r.ause:.4f}[/]")
    t.add_row("AUSE (random removal)", f"{r.ause_random:.4f}")
    half = len(r.fractions) // 2
    t.add_row("MAE kept after removing 50% (unc / oracle)", f"{r.uncertainty[half] * r.mae:.5f} / {r.oracle[half] * r.mae:.5f}")
    return t
