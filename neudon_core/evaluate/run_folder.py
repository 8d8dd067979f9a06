"""`neudon eval RUN`: find the mesh, the scene, its GT and normalisation from a run folder, and evaluate.

Default frame: the scene's NORMALISED frame (x_norm = (x_world - center) * scale), where the object lies in
the unit sphere and thresholds mean the same on every scene; `frame="world"` evaluates in world units with
the default thresholds converted (t / scale). Protocol `scannetpp` always works in the world (= GT) frame
with the scene's own cameras.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import runs
from ..errors import InputError
from ..scene.model import Scene
from .metrics import GeometryMetrics, check_threshold, evaluate_surfaces
from .scannetpp import ScannetppConfig, evaluate_scannetpp
from .sparsification import SparsificationResult, sparsification
from .surfaces import Surface, check_surface, load_surface

RUN_THRESHOLDS = (0.01, 0.005)  # normalised units; the first is the primary one (demo: F1 >= 0.97 / 0.8)
VARIANCE_PROP = "sdf_variance"
FRAMES = ("normalized", "world")


@dataclass
class Evaluation:
    metrics: GeometryMetrics
    sparsification: SparsificationResult | None = None
    out_dir: Path | None = None
    written: dict[str, Path] = field(default_factory=dict)


def run_scene(run_dir: str | Path) -> Scene:
    """The scene a run was trained on (run.json "scene"; relative paths tried from cwd, then the run)."""
    run_dir = runs.check_run(run_dir, need_checkpoint=False)
    info = runs.read_run_info(run_dir)
    sp = info.get("scene")
    if not sp:
        raise InputError(f"{run_dir / runs.RUN_INFO}: has no \"scene\" entry")
    p = Path(sp)
    if not p.exists() and not p.is_absolute() and (run_dir / p).exists():
        p = run_dir / p
    return Scene.load(p, check_files=False)


def variance_of(mesh: Surface) -> np.ndarray:
    v = mesh.vertex_props.get(VARIANCE_PROP)
    if v is None:
        raise InputError(
            f"{mesh.name}: mesh has no per-vertex '{VARIANCE_PROP}' property (write it with `neudon mesh`), "
            "needed for --uncertainty"
        )
    return v


def evaluate_mesh_pair(
    pred: Surface,
    gt: Surface,
    thresholds: Sequence[float],
    n_points: int | None = None,
    density: float | None = None,
    seed: int = 0,
    uncertainty: bool = False,
) -> Evaluation:
    """The plain protocol (both surfaces already in one frame) plus, optionally, sparsification."""
    ts = [check_threshold(t) for t in thresholds]
    m = evaluate_surfaces(pred, gt, ts[0], n_points=n_points, density=density, seed=seed, extra_thresholds=ts[1:])
    sp = sparsification(pred.vertices, variance_of(pred), gt, seed=seed) if uncertainty else None
    return Evaluation(m, sp)


def evaluate_run(
    run_dir: str | Path,
    frame: str = "normalized",
    thresholds: Sequence[float] | None = None,
    protocol: str = "standard",
    mesh_path: str | Path | None = None,
    gt_path: str | Path | None = None,
    n_points: int | None = None,
    density: float | None = None,
    seed: int = 0,
    uncertainty: bool = False,
    allow_non_manifold: bool = False,
    scannetpp: ScannetppConfig | None = None,
) -> Evaluation:
    """Evaluate RUN/mesh.ply (or `mesh_path`) against the scene's gt_mesh (or `gt_path`)."""
    if frame not in FRAMES:
        raise InputError(f"--frame: expected one of {', '.join(FRAMES)}, got {frame!r}")
    run_dir = Path(run_dir)
    scene = run_scene(run_dir)
    mp = Path(mesh_path) if mesh_path is not None else run_dir / runs.MESH
    if not mp.is_file():
        raise InputError(f"{mp}: run has no mesh yet (create it with `neudon mesh {run_dir}`)")
    gp = Path(gt_path) if gt_path is not None else scene.gt_mesh_path()
    if gp is None:
        raise InputError(f"{scene.path}: scene has no gt_mesh; pass --gt GT (or use --protocol tnt)")
    pred = check_surface(load_surface(mp, "mesh"), "mesh", allow_non_manifold)
    gt = check_surface(load_surface(gp, "ground truth"), "ground truth")
    if protocol == "scannetpp":
        cfg = scannetpp or ScannetppConfig()
        cfg = replace(cfg, threshold=check_threshold(thresholds[0]) if thresholds else cfg.threshold)
        if n_points is not None:
            cfg = replace(cfg, n_points=n_points)
        m = evaluate_scannetpp(pred, gt, [f.camera for f in scene.frames], cfg, seed, [check_threshold(t) for t in thresholds[1:]] if thresholds else ())
        sp = sparsification(pred.vertices, variance_of(pred), gt, seed=seed) if uncertainty else None
        m.info.update({"frame": "world", "run": str(run_dir)})
        return Evaluation(m, sp, run_dir / runs.EVAL)
    if protocol != "standard":
        raise InputError(f"--protocol: {protocol!r} is not handled here")
    norm = scene.normalization
    if thresholds:
        ts = list(thresholds)
    else:
        ts = list(RUN_THRESHOLDS) if frame == "normalized" else [t / norm.scale for t in RUN_THRESHOLDS]
    if frame == "normalized":
        pred, gt = pred.transformed(norm.to_normalized), gt.transformed(norm.to_normalized)
    if gt.is_mesh:
        ev = evaluate_mesh_pair(pred, gt, ts, n_points, density, seed, uncertainty)
        ev.metrics.info["protocol"] = "standard"
    else:  # a fused depth scan: precision only where it has points (evaluate.point_reference)
        from .point_reference import COVER_VOXEL, evaluate_point_reference

        voxel = COVER_VOXEL if frame == "normalized" else COVER_VOXEL / norm.scale
        m = evaluate_point_reference(pred, gt, check_threshold(ts[0]), n_points or 200_000, seed,
                                     [check_threshold(t) for t in ts[1:]], voxel)
        sp = None
        if uncertainty:  # the vertices the precision side keeps
            from .point_reference import covered_mask

            cov = covered_mask(pred.vertices, gt.vertices, voxel)
            sp = sparsification(pred.vertices[cov], variance_of(pred)[cov], gt, seed=seed)
        ev = Evaluation(m, sp)
    ev.metrics.info.update({"frame": frame, "run": str(run_dir), "pred": str(mp), "gt": str(gp)})
    ev.out_dir = run_dir / runs.EVAL
    return ev


def tnt_log_for_run(run_dir: str | Path, name: str) -> Path:
    """The reconstruction's camera .log for a T&T-imported scene: scene.source["tnt_log"], else
    SCENE/NAME.log, else RUN/NAME.log."""
    run_dir = Path(run_dir)
    scene = run_scene(run_dir)
    cands = []
    src = scene.source.get("tnt_log") if isinstance(scene.source, dict) else None
    if src:
        cands.append(scene.root / src)
    cands += [scene.root / f"{name}.log", run_dir / f"{name}.log"]
    for c in cands:
        if c.is_file():
            return c
    raise InputError(
        f"{run_dir}: no camera trajectory .log for {name} (looked for {', '.join(str(c) for c in cands)}); pass --traj"
    )
