"""The pipeline layer: one fit -> mesh -> eval entry as a function, used by `neudon demo` and `neudon bench`
(which never import each other). Below it: train, mesh, evaluate; above it: demo, bench, the CLI.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import runs
from .errors import InputError
from .progress import console

THRESHOLDS = (0.005, 0.01)  # normalised units (object inside the unit sphere)


@dataclass
class EntryResult:
    """Numbers of one fit -> mesh -> eval entry (JSON-ready)."""

    metrics: dict[str, Any]
    timings: dict[str, float]
    fit: dict[str, Any]
    evaluation: Any = field(default=None, repr=False)  # evaluate.run_folder.Evaluation (not serialised)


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
    from .evaluate.report import write_report
    from .evaluate.run_folder import evaluate_run
    from .mesh.runs import mesh_run
    from .train import fit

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
