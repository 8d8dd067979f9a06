"""The whole pipeline on one call: synthetic scene -> fit -> mesh -> eval -> report folder.

`fit_mesh_eval` is the shared core of `neudon demo` and `neudon bench quality`: one (scene, config)
entry trained, meshed and evaluated, with the wall time of each phase.

Re-running the demo into an existing DIR is refused unless `force=True`; `force` only ever clears a
folder that holds the demo's marker file (demo.json), so a mistyped path cannot wipe unrelated data.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_json
from ..errors import InputError
from ..progress import console
from ..pipeline import EntryResult, fit_mesh_eval
from .config import MARKER, DemoConfig

REPORT = "report"
SCENE = "scene"
RUN = "run"
PHASES = ("scene", "fit", "mesh", "eval", "report")


@dataclass
class DemoResult:
    out_dir: Path
    report_dir: Path
    metrics: dict[str, Any]
    timings: dict[str, float]
    files: dict[str, Path]


def _phase(name: str, i: int, n: int) -> None:
    console.rule(f"[bold][{i}/{n}] {name}")


def prepare_out_dir(out: Path, force: bool) -> None:
    """Refuse a non-empty DIR unless `force` and it is a demo folder; then clear what the demo writes."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise InputError(f"{out}: output folder is not empty (pass --force to overwrite an earlier demo, or choose another folder)")
        if not (out / MARKER).is_file():
            raise InputError(f"{out}: folder is not empty and is not a neudon demo folder (no {MARKER}); refusing to overwrite it even with --force")
        for sub in (SCENE, RUN, REPORT):
            if (out / sub).is_dir():
                shutil.rmtree(out / sub)
        (out / MARKER).unlink()
    out.mkdir(parents=True, exist_ok=True)


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(float(v))


def run_demo(dc: DemoConfig) -> DemoResult:
    """Generate the synthetic scene, fit, mesh, evaluate and write DIR/report (see module docstring)."""
    from ..report.machine import machine_info
    from ..synthetic.scenes import generate_scene
    from ..train import resolve_config
    from .report import write_demo_report

    dc.validate()
    out = Path(dc.out)
    cfg = resolve_config(dc.preset, dc.profile or "cpu", dc.iters, dc.overrides)  # config errors before any work
    prepare_out_dir(out, dc.force)
    write_json(out / MARKER, {"what": "neudon demo", "status": "running", "settings": _settings(dc, cfg)})
    n = len(PHASES)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    _phase(f"synthetic {dc.kind} scene", 1, n)
    t = time.perf_counter()
    scene = generate_scene(out / SCENE, dc.kind, n_views=dc.views, width=dc.size, height=dc.size, seed=dc.seed,
                           progress=dc.progress, masks=dc.masks)
    timings["scene"] = time.perf_counter() - t

    _phase(f"fit ({cfg.preset}, {cfg.profile} profile, {cfg.train.iters} iterations)", 2, n)
    # phases 2-4 (fit, mesh, eval) share one helper with `neudon bench quality`
    entry = _fit_mesh_eval_with_rules(out, cfg, dc)
    timings.update(entry.timings)

    _phase("report", 5, n)
    t = time.perf_counter()
    machine = machine_info(dc.device)
    files = write_demo_report(out, scene, cfg, dc, entry, machine, timings)
    timings["report"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    # the final metrics.json / report.md carry the report phase and the total too
    files = write_demo_report(out, scene, cfg, dc, entry, machine, timings, pictures=False, previous=files)
    write_json(out / MARKER, {"what": "neudon demo", "status": "done", "settings": _settings(dc, cfg),
                              "report": str(out / REPORT / "report.md")})
    return DemoResult(out, out / REPORT, entry.metrics, timings, files)


def _fit_mesh_eval_with_rules(out: Path, cfg, dc: DemoConfig) -> EntryResult:
    from ..progress import console as _c

    entry = fit_mesh_eval(out / SCENE, out / RUN, cfg, res=dc.res, device=dc.device, progress=dc.progress)
    bad = [k for k in ("accuracy", "completeness", "chamfer") if not _finite(entry.metrics.get(k))]
    if bad:
        _c.print(f"[yellow]warning: non-finite metrics {', '.join(bad)}[/]")
    return entry


def _settings(dc: DemoConfig, cfg) -> dict[str, Any]:
    return {"kind": dc.kind, "preset": cfg.preset, "profile": cfg.profile, "iters": cfg.train.iters, "res": dc.res,
            "views": dc.views, "size": dc.size, "seed": dc.seed, "masks": dc.masks, "overrides": list(dc.overrides)}


def per_vertex_error(mesh_path: Path, scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, faces, distance to GT) of the predicted mesh, all in the normalised frame."""
    from ..evaluate.sparsification import distances_to_surface
    from ..evaluate.surfaces import load_surface

    norm = scene.normalization
    pred = load_surface(mesh_path, "mesh").transformed(norm.to_normalized)
    gt = load_surface(scene.gt_mesh_path(), "ground truth").transformed(norm.to_normalized)
    return pred.vertices, pred.faces, distances_to_surface(pred.vertices, gt)
