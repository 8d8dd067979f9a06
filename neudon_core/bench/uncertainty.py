"""`neudon bench uncertainty RUN`: does the learned uncertainty find the ambiguous surfaces?

What it measures on a trained, meshed run (all in the scene's normalised frame):
- Spearman rank correlation of the mesh's per-vertex variance with its geometric error (distance to the
  GT mesh or reference points) and, on held-out views, of the rendered variance with the pixel's colour
  residual and with the geometric error of its depth point;
- on scenes that know their parts (the built-in synthetic ones): variance, learned scale s and the adaptive
  weight w (supp. eq. 3, min-max over the whole mesh) on textured vs textureless surface, with the error;
- from the run's log: the share of samples whose s_u is below the scale bound (phi_s has gradient there)
  and the mean variance, per stage;
- a PNG per held-out view: |colour residual|, geometric error, variance, scale side by side.
A variance that ranks the error has a positive Spearman; a faithful NeuDonatello puts the textureless
parts' variance above the textured parts'.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import runs
from ..errors import InputError


@dataclass
class UncertaintyBenchConfig:
    run: Path
    views: int = 2  # held-out views rendered
    width: int = 160  # render width of each view
    out: Path | None = None  # default RUN/uncertainty


def spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Rank correlation over the finite pairs; None with fewer than 3 of them or a constant side."""
    from scipy.stats import spearmanr

    a, b = np.asarray(a, dtype=np.float64).ravel(), np.asarray(b, dtype=np.float64).ravel()
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.ptp(a[ok]) == 0 or np.ptp(b[ok]) == 0:
        return None
    return float(spearmanr(a[ok], b[ok]).statistic)


def textureless_labels(kind: str, x: np.ndarray, normals: np.ndarray) -> np.ndarray | None:
    """True where a built-in synthetic scene's surface has constant albedo (object: torus and dent; room:
    walls, ceiling and cabinet), from the nearest part; None for any other scene."""
    from ..synthetic import geometry as G

    if kind == "object":
        _, part = G.object_albedo(x)
        names = G.OBJECT_PARTS
        return np.isin(np.asarray(names)[part], G.TEXTURELESS_OBJECT_PARTS)
    if kind == "room":
        _, part = G.room_albedo(x, normals)
        names = np.asarray(G.ROOM_PARTS)[part]
        floor = (names == "shell") & (normals[:, 2] > 0.7)  # the shell's planks; walls and ceiling are plain
        return ((names == "shell") & ~floor) | (names == "cabinet")
    return None


def stage_log_stats(run_dir: Path) -> list[dict[str, Any]]:
    """Per stage, from log.jsonl: mean share of samples below the scale bound, mean scale and variance."""
    by: dict[int, list[dict[str, Any]]] = {}
    for _, r in runs.read_log(run_dir):
        if "stage" in r and "step" in r:
            by.setdefault(int(r["stage"]), []).append(r)
    out = []
    for st, rs in sorted(by.items()):
        row: dict[str, Any] = {"stage": st, "records": len(rs)}
        for k in ("s_free", "s_mean", "var_mean", "mc_share"):
            v = [r[k] for r in rs if isinstance(r.get(k), (int, float))]
            row[k] = float(np.mean(v)) if v else None
        out.append(row)
    return out


def run_uncertainty_bench(cfg: UncertaintyBenchConfig) -> dict[str, Any]:
    import torch

    from ..evaluate.run_folder import run_scene, variance_of
    from ..evaluate.sparsification import distances_to_surface
    from ..evaluate.surfaces import load_surface
    from ..checkpoint import load_fields
    from ..train.losses import adaptive_weights
    from ..method.schedules import s_bound

    run_dir = runs.check_run(cfg.run)
    mesh_path = run_dir / runs.MESH
    if not mesh_path.is_file():
        raise InputError(f"{mesh_path}: run has no mesh yet (create it with `neudon mesh {run_dir}`)")
    scene = run_scene(run_dir)
    gp = scene.gt_mesh_path()
    if gp is None:
        raise InputError(f"{scene.path}: scene has no ground truth (gt_mesh); the diagnostics need one")
    norm = scene.normalization
    mesh = load_surface(mesh_path, "mesh")
    var = variance_of(mesh).astype(np.float64) * norm.scale**2  # the PLY stores world units
    verts = norm.to_normalized(mesh.vertices)
    gt = load_surface(gp, "ground truth").transformed(norm.to_normalized)
    err = distances_to_surface(verts, gt)
    fields, tcfg, _, _ = load_fields(run_dir, "cpu")
    fields.eval()
    x = torch.from_numpy(verts.astype(np.float32))
    with torch.no_grad():
        bound = s_bound(tcfg, tcfg.train.iters - 1)
        scale = np.concatenate([_scale_at(fields, x[i : i + 65536], bound) for i in range(0, len(x), 65536)])
    w = adaptive_weights(torch.from_numpy(var), tcfg.loss.mu, tcfg.loss.eta, tcfg.loss.k, tcfg.loss.tau).numpy()
    report: dict[str, Any] = {
        "run": str(run_dir), "preset": tcfg.preset, "vertices": int(len(verts)),
        "spearman_var_error": spearman(var, err), "spearman_scale_error": spearman(scale, err),
        "stages": stage_log_stats(run_dir), "parts": [], "views": [],
    }
    synth = (scene.source.get("synthetic") or {}).get("kind") if isinstance(scene.source, dict) else None
    labels = None
    if synth in ("object", "room"):
        labels = textureless_labels(synth, verts, _vertex_normals(verts, mesh.faces))
    if labels is not None:
        for name, sel in (("textured", ~labels), ("textureless", labels)):
            if sel.any():
                report["parts"].append({"part": name, "share": float(sel.mean()), "variance": float(np.median(var[sel])),
                                        "scale": float(np.median(scale[sel])), "w": float(np.mean(w[sel])),
                                        "error": float(np.mean(err[sel])),
                                        "within_0.01": float(np.mean(err[sel] < 0.01))})
    out = Path(cfg.out) if cfg.out is not None else run_dir / "uncertainty"
    out.mkdir(parents=True, exist_ok=True)
    report["views"] = _views(run_dir, scene, tcfg, gt, cfg, out)
    from ..atomic import write_json

    write_json(out / "uncertainty.json", report)
    report["out"] = str(out)
    return report


def _scale_at(fields, x, bound: float):
    """The scale s = min(s_u, bound) at surface points, looking along -normal (a camera facing them)."""
    import torch

    f, z, feats, g = fields.geometry.forward_with_grad(x)
    d = -torch.nn.functional.normalize(g, dim=-1)
    v = fields.variance(x, feats)
    return fields.scale(z, d, v).clamp(max=bound).numpy()


def _vertex_normals(v: np.ndarray, f: np.ndarray | None) -> np.ndarray:
    import trimesh

    if f is None or len(f) == 0:
        return np.tile([0.0, 0.0, 1.0], (len(v), 1))
    return np.asarray(trimesh.Trimesh(v, f, process=False).vertex_normals)


def _views(run_dir: Path, scene, tcfg, gt, cfg: UncertaintyBenchConfig, out: Path) -> list[dict[str, Any]]:
    """Render held-out views: Spearman per view and the error | variance | scale picture."""
    import torch

    from ..evaluate.sparsification import distances_to_surface
    from ..train.trainer import Trainer

    tr = Trainer(scene, tcfg, torch.device("cpu"))
    from ..checkpoint import load_checkpoint

    ck = load_checkpoint(runs.checkpoint_path(run_dir))
    tr.fields.load_state_dict(ck["fields"])
    tr.step_i = int(ck.get("step", tcfg.train.iters))
    tr.fields.eval()
    test = tr.scene.split_indices("test") or list(range(len(tr.scene.frames)))
    rows = []
    for k, fi in enumerate(test[: max(cfg.views, 0)]):
        r = tr.render_image(fi, cfg.width)
        if "var_map" not in r:
            break
        res = np.abs(r["rgb"] - r["gt"]).mean(-1)
        rays_o, rays_d = _pixel_rays(tr, fi, r["depth"].shape)
        pts = rays_o + rays_d * r["depth"].reshape(-1, 1)
        hit = r["acc"].reshape(-1) > 0.5
        geo = np.full(len(pts), np.nan)
        if hit.any():
            geo[hit] = distances_to_surface(pts[hit], gt)
        geo = geo.reshape(res.shape)
        on = hit.reshape(res.shape)  # surface pixels only: the backdrop has neither variance nor residual
        png = out / f"view_{k}.png"
        _picture(png, r["gt"], res, geo, np.where(on, r["var_map"], np.nan), np.where(on, r["scale_map"], np.nan))
        rows.append({"frame": int(fi), "spearman_var_residual": spearman(r["var_map"][on], res[on]),
                     "spearman_var_error": spearman(r["var_map"][on], geo[on]), "picture": str(png)})
    return rows


def _pixel_rays(tr, fi: int, shape) -> tuple[np.ndarray, np.ndarray]:
    from ..train.data import image_rays

    rays, _, _, _ = image_rays(tr.scene, fi, tr.device, shape[1])
    # the renderer's depth is the weights' mean t along d, so o + t d is the depth point
    return rays["o"].cpu().numpy().astype(np.float64), rays["d"].cpu().numpy().astype(np.float64)


def _picture(path: Path, photo, residual, geo_err, var_map, scale_map) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..atomic import write_with

    fig, ax = plt.subplots(1, 5, figsize=(15, 3.4))
    panels = [(np.clip(photo, 0, 1), "photo (held out)", None), (residual, "|colour residual|", "magma"),
              (geo_err, "geometric error", "magma"), (np.log10(np.maximum(var_map, 1e-12)), "log10 SDF variance", "viridis"),
              (np.log10(np.maximum(scale_map, 1e-12)), "log10 scale s", "cividis")]
    for a, (img, title, cmap) in zip(ax, panels):
        lim = {}
        if cmap is not None and np.isfinite(img).any():  # robust limits: a few outliers must not flatten the map
            lim = dict(zip(("vmin", "vmax"), np.nanpercentile(img, [2, 98])))
        im = a.imshow(img, cmap=cmap, **lim)
        a.set_title(title, fontsize=9)
        a.axis("off")
        if cmap is not None:
            fig.colorbar(im, ax=a, fraction=0.046, pad=0.02)
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)


def rich_tables(report: dict[str, Any]):
    from rich.table import Table

    from ..report.markdown import fmt

    t = Table(title=f"uncertainty diagnostics: {report['run']} ({report['preset']})")
    t.add_column("measure")
    t.add_column("value", justify="right")
    t.add_row("Spearman(vertex variance, geometric error)", fmt(report["spearman_var_error"], 3))
    t.add_row("Spearman(vertex scale s, geometric error)", fmt(report["spearman_scale_error"], 3))
    for v in report["views"]:
        t.add_row(f"view {v['frame']}: Spearman(variance, colour residual)", fmt(v["spearman_var_residual"], 3))
        t.add_row(f"view {v['frame']}: Spearman(variance, geometric error)", fmt(v["spearman_var_error"], 3))
    out = [t]
    if report["parts"]:
        p = Table(title="by part (medians of variance and scale; mean w and error)")
        for c in ("part", "share", "variance", "scale s", "w", "error", "within 0.01"):
            p.add_column(c, justify="left" if c == "part" else "right")
        for r in report["parts"]:
            p.add_row(r["part"], f"{r['share']:.0%}", f"{r['variance']:.3g}", f"{r['scale']:.3g}", f"{r['w']:.3f}",
                      f"{r['error']:.4f}", f"{r['within_0.01']:.3f}")
        out.append(p)
    if report["stages"]:
        s = Table(title="per stage (log.jsonl means)")
        for c in ("stage", "share of samples below the scale bound", "scale s", "variance", "per-draw colour share"):
            s.add_column(c, justify="right")
        for r in report["stages"]:
            s.add_row(str(r["stage"]), fmt(r["s_free"], 3), fmt(r["s_mean"], 4), fmt(r["var_mean"], 4), fmt(r["mc_share"], 3))
        out.append(s)
    return out
