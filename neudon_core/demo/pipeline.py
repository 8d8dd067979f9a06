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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import runs
from ..atomic import write_json
from ..errors import InputError
from ..progress import console
from .config import MARKER, THRESHOLDS, DemoConfig

REPORT = "report"
SCENE = "scene"
RUN = "run"
PHASES = ("scene", "fit", "mesh", "eval", "report")


@dataclass
class EntryResult:
    """Numbers of one fit -> mesh -> eval entry (JSON-ready)."""

    metrics: dict[str, Any]
    timings: dict[str, float]
    fit: dict[str, Any]
    evaluation: Any = field(default=None, repr=False)  # evaluate.run_folder.Evaluation (not serialised)


@dataclass
class DemoResult:
    out_dir: Path
    report_dir: Path
    metrics: dict[str, Any]
    timings: dict[str, float]
    files: dict[str, Path]


def _phase(name: str, i: int, n: int) -> None:
    console.rule(f"[bold][{i}/{n}] {name}")


def summarize(ev, psnr: float | None, thresholds=THRESHOLDS) -> dict[str, Any]:
    """Flat metrics: Acc/Comp/Chamfer, P/R/F1 at each threshold, AUSE (None without uncertainty), PSNR."""
    m = ev.metrics
    out: dict[str, Any] = {"accuracy": m.acc, "completeness": m.comp, "chamfer": m.chamfer}
    at = {round(a.threshold, 9): a for a in m.at}
    for t in thresholds:
        a = at.get(round(t, 9))
        for k in ("precision", "recall", "f1"):
            out[f"{k}@{t:g}"] = None if a is None else float(getattr(a, k))
    sp = ev.sparsification
    out["ause"] = None if sp is None else float(sp.ause)
    out["ause_random"] = None if sp is None else float(sp.ause_random)
    out["psnr"] = psnr
    out["n_pred_points"], out["n_gt_points"] = m.n_pred, m.n_gt
    return out


def fit_mesh_eval(scene_dir: str | Path, run_dir: str | Path, cfg, res: int = 512, device: str | None = None,
                  progress: bool = True, thresholds=THRESHOLDS, eval_dir: str | Path | None = None) -> EntryResult:
    """Train (resuming an unfinished run of the same config), mesh at `res` and evaluate one entry."""
    from ..evaluate.report import write_report
    from ..evaluate.run_folder import evaluate_run
    from ..mesh.runs import mesh_run
    from ..train import fit

    run_dir = Path(run_dir)
    timings: dict[str, float] = {}
    t = time.perf_counter()
    resume = runs.checkpoint_path(run_dir).is_file()
    info = runs.read_run_info(run_dir) if resume else {}
    if resume and info.get("status") == "done" and int(info.get("step", 0)) >= cfg.train.iters:
        fr = {"step": info["step"], "status": "done", "psnr_test": info.get("psnr_test"), "s_per_it": info.get("s_per_it"),
              "train_wall_s": info.get("train_wall_s"), "reused": True}
    else:
        r = fit(scene_dir, run_dir, cfg, resume=resume, device=device, show_progress=progress)
        if r.status != "done":
            raise InputError(f"{run_dir}: fit ended with status {r.status!r} at step {r.step}")
        fr = {"step": r.step, "status": r.status, "psnr_test": r.psnr_test, "s_per_it": r.s_per_it, "train_wall_s": r.wall_s,
              "resumed": resume}
    timings["fit"] = time.perf_counter() - t

    t = time.perf_counter()
    _, mres = mesh_run(run_dir, res=res, device=device, progress=progress, uncertainty=bool(cfg.model.uncertainty))
    timings["mesh"] = time.perf_counter() - t

    t = time.perf_counter()
    with console.status("evaluating (Acc / Comp / P / R / F1, sparsification)"):
        ev = evaluate_run(run_dir, thresholds=list(thresholds), uncertainty=bool(cfg.model.uncertainty))
        write_report(ev.metrics, eval_dir or run_dir / runs.EVAL, ev.sparsification)
    timings["eval"] = time.perf_counter() - t
    metrics = summarize(ev, fr.get("psnr_test"), thresholds)
    metrics["mesh_vertices"] = int(mres.stats.get("vertices", len(mres.vertices)))
    return EntryResult(metrics, timings, fr, ev)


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
    from ..scene.synthetic import generate_scene
    from ..train import resolve_config
    from .report import write_demo_report

    dc.validate()
    out = Path(dc.out)
    cfg = resolve_config(dc.preset, dc.profile, dc.iters, dc.overrides)  # config errors before any work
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
