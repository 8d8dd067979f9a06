"""The demo's report folder: mesh, held-out-view pictures, error-coloured mesh views, metrics.json, report.md.

DIR/report/mesh.ply                  the predicted mesh (world frame; a hard link to DIR/run/mesh.ply, else a copy)
DIR/report/view_{gt,rgb,depth,normal,uncertainty}.png   a held-out view rendered by the trained field
DIR/report/error_view{0,1}.png       the mesh coloured by distance to the GT (capped at 3 x 0.005)
DIR/report/metrics.json              all numbers (metrics, timings, machine, settings)
DIR/report/report.md                 the table, pictures and how it was made
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from .. import runs
from ..atomic import write_json, write_text
from ..report.machine import machine_line
from ..report.markdown import fmt, md_table
from .config import THRESHOLDS

ERROR_THRESHOLD = THRESHOLDS[0]  # colour cap = 3 x the finer threshold: differences at the 0.005 scale show


def _link_or_copy(src: Path, dst: Path) -> Path:
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
    return dst


def write_demo_report(out: Path, scene, cfg, dc, entry, machine: dict[str, Any], timings: dict[str, float],
                      pictures: bool = True, previous: dict[str, Path] | None = None) -> dict[str, Path]:
    """Write (or, with pictures=False, only refresh metrics.json / report.md of) DIR/report."""
    from ..report.error_views import save_error_views
    from .pipeline import REPORT, RUN, per_vertex_error
    from .views import render_held_out, save_view_pngs, view_psnr

    rep = out / REPORT
    rep.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = dict(previous or {})
    extra: dict[str, Any] = {}
    run = out / RUN
    if pictures:
        files["mesh"] = _link_or_copy(run / runs.MESH, rep / "mesh.ply")
        frame, maps = render_held_out(run, device=dc.device)
        files.update(save_view_pngs(maps, rep))
        extra["held_out_frame"] = int(frame)
        extra["held_out_file"] = scene.frames[frame].file
        extra["held_out_psnr"] = view_psnr(maps)
        v, f, d = per_vertex_error(run / runs.MESH, scene)
        cap = 3.0 * ERROR_THRESHOLD
        for k, p in enumerate(save_error_views(v, f, d, cap, rep / "error", 2, dc.snapshot_size, "distance to GT")):
            files[f"error_view{k}"] = p
        extra["vertex_error_median"] = float(np.median(d)) if len(d) else None
        extra["vertex_error_p95"] = float(np.percentile(d, 95)) if len(d) else None
        write_json(rep / ".views.json", extra)
    else:
        import json

        p = rep / ".views.json"
        extra = json.loads(p.read_text()) if p.is_file() else {}
    doc = {
        "metrics": entry.metrics,
        "views": extra,
        "timings_s": timings,
        "fit": entry.fit,
        "settings": {"kind": dc.kind, "preset": cfg.preset, "profile": cfg.profile, "iters": cfg.train.iters,
                     "mesh_res": dc.res, "views": len(scene.frames), "image_size": [scene.frames[0].camera.width, scene.frames[0].camera.height],
                     "seed": dc.seed, "overrides": list(dc.overrides), "thresholds": list(THRESHOLDS), "frame": "normalized"},
        "machine": machine,
    }
    files["metrics"] = write_json(rep / "metrics.json", doc)
    files["report"] = write_text(rep / "report.md", report_markdown(doc, files))
    return files


def metrics_rows(m: dict[str, Any]) -> list[tuple[str, str]]:
    rows = [("Accuracy (pred → GT, mean)", fmt(m.get("accuracy"), 5)), ("Completeness (GT → pred, mean)", fmt(m.get("completeness"), 5)),
            ("Chamfer", fmt(m.get("chamfer"), 5))]
    for t in THRESHOLDS:
        rows += [(f"Precision @ {t:g}", fmt(m.get(f"precision@{t:g}"))), (f"Recall @ {t:g}", fmt(m.get(f"recall@{t:g}"))),
                 (f"**F1 @ {t:g}**", f"**{fmt(m.get(f'f1@{t:g}'))}**")]
    rows += [("AUSE (uncertainty vs oracle; random removal in brackets)",
              fmt(m.get("ause")) + (f" ({fmt(m.get('ause_random'))})" if m.get("ause_random") is not None else "")),
             ("PSNR, held-out views (dB)", fmt(m.get("psnr"), 2))]
    return rows


def report_markdown(doc: dict[str, Any], files: dict[str, Path]) -> str:
    s, m, t, v = doc["settings"], doc["metrics"], doc["timings_s"], doc["views"]
    lines = ["# neudon demo report", "",
             f"Built-in synthetic **{s['kind']}** scene ({s['views']} views, {s['image_size'][0]}x{s['image_size'][1]} px), "
             f"preset `{s['preset']}`, `{s['profile']}` profile, {s['iters']} iterations, mesh resolution {s['mesh_res']}^3. "
             "Distances are in normalised units (the object lies inside the unit sphere).", "",
             "## Geometry and uncertainty", "", md_table(["metric", "value"], metrics_rows(m)), ""]
    lines += ["## Wall time per phase", "",
              md_table(["phase", "seconds"], [(k, f"{t[k]:.1f}") for k in ("scene", "fit", "mesh", "eval", "report", "total") if k in t]),
              "", f"Machine: {machine_line(doc['machine'])}.", ""]
    if files:
        lines += ["## Pictures", ""]
        if v.get("held_out_file"):
            lines.append(f"Held-out view `{v['held_out_file']}` (PSNR {fmt(v.get('held_out_psnr'), 2)} dB), rendered by the trained field:")
            lines.append("")
        pics = [(k, files[k]) for k in ("gt", "rgb", "depth", "normal", "uncertainty") if k in files]
        if pics:
            lines.append(" ".join(f"![{k}]({p.name})" for k, p in pics))
            lines.append("")
            lines.append("Left to right: " + ", ".join(k if k != "uncertainty" else "SDF variance β_f² (log)" for k, _ in pics) + ".")
            lines.append("")
        errs = [files[k] for k in ("error_view0", "error_view1") if k in files]
        if errs:
            lines.append(f"Predicted mesh coloured by distance to the GT surface (blue on it, red at ≥ {3 * ERROR_THRESHOLD:g}):")
            lines.append("")
            lines.append(" ".join(f"![error view]({p.name})" for p in errs))
            lines.append("")
    if "mesh" in files:
        lines += [f"Mesh: [`{files['mesh'].name}`]({files['mesh'].name}) (world frame, vertex colours, per-vertex SDF variance)."]
    lines += ["", "Reproduce: `neudon demo -o DIR" + (f" --iters {s['iters']}" if s["iters"] else "") + f" --res {s['mesh_res']}"
              + f" --preset {s['preset']} --profile {s['profile']}`.", ""]
    return "\n".join(lines)
