"""`neudon bench real`: the real captures in ../shared/data through prepare -> fit -> mesh at the default fit.

Users judge a reconstruction by looking at it and by whether it is one piece, so each entry reports the
held-out PSNR (inside the masks too where the capture has them), the mesh's sanity (share of faces in its
largest component, share outside the region of interest), wall time and s/it, and writes a picture: the
held-out photo beside the mesh seen from the same camera. Entries are cached as OUT/results/NAME.json with
the settings that made them; a fit that stopped resumes from its checkpoint. One entry is not a photo: the
built-in demo object without masks, scored against its own mesh and timed against issue 15's 15 minutes.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import runs
from ..atomic import write_json
from ..errors import ConfigError, InputError
from ..progress import console

MD_SECTION = "bench-real"


@dataclass(frozen=True)
class Capture:
    name: str
    folder: str  # under the data root
    reader: str  # a `prepare --from` format, or "sfm" (pycolmap on `path`)
    path: str = "."  # inside the folder: what the reader (or SfM) is given
    kind: str | None = None
    masks: bool = True  # False: the source's masks are dropped (an unmasked capture)
    what: str = ""
    budget_min: float | None = None  # a wall-clock target from scene to scores (the table says whether it held)
    views: int | None = None  # reader "builtin": the synthetic scene's size (None: the demo's own)
    size: int | None = None


CAPTURES = (
    Capture("dtu_scan24", "dtu_scan24", "dtu", what="real DTU object, masks, 49 x 800x600"),
    Capture("fox", "fox", "sfm", "images", what="phone frames of a mounted fox head, SfM by neudon, 67 x 1080x1920"),
    Capture("figurine", "figurine_colmap", "colmap", what="real photos on a desk, COLMAP model, 23 x 1000x658"),
    Capture("lego", "lego_train", "blender", what="NeRF-synthetic lego, alpha masks, 100 x 400x400"),
    Capture("lego_nomask", "lego_train", "blender", masks=False, what="the same on white, masks dropped"),
    Capture("icl_livingroom1", "icl_livingroom1", "transforms", kind="indoor",
            what="photo-realistic room corner, textureless walls, 71 x 640x480"),
    # Not a photo: the reference of issue 15's first acceptance point (>= 28 dB, F1@0.01 >= 0.95 within 15
    # minutes on 2 cores). Its time target lives here, not in a test, and it scores against its own mesh.
    Capture("demo_nomask", "", "builtin", kind="object", masks=False, budget_min=15.0,
            what="the built-in demo object rendered without masks, 64 x 160x160"),
)
NAMES = tuple(c.name for c in CAPTURES)


@dataclass
class RealBenchConfig:
    captures: tuple[str, ...] = NAMES
    data: Path = Path("../shared/data")
    out: Path = Path("bench-real")
    preset: str = "neudonatello"
    profile: str = "cpu"
    iters: int | None = None
    res: int = 384
    overrides: list[str] = field(default_factory=list)
    pictures: Path | None = None  # also copy each entry's picture here (e.g. examples/real)
    device: str | None = None
    cached_only: bool = False

    def validate(self) -> None:
        for c in self.captures:
            if c not in NAMES:
                raise ConfigError(f"--captures: unknown capture {c!r} (expected {', '.join(NAMES)})")
        if self.res < 32:
            raise ConfigError(f"--res must be at least 32, got {self.res}")


def capture(name: str) -> Capture:
    return next(c for c in CAPTURES if c.name == name)


def prepare_capture(c: Capture, data: Path, out: Path) -> tuple[Path, float]:
    """The scene folder of a capture (made once; reused while its scene.json is there)."""
    from ..scene.formats import ReaderOptions, read_scene

    scene_dir = out / "scenes" / c.name
    if (scene_dir / "scene.json").is_file():
        return scene_dir, 0.0
    src = data / c.folder / c.path
    if c.reader != "builtin" and not src.exists():
        raise InputError(f"{src}: capture {c.name!r} not found (is --data the shared data folder?)")
    if scene_dir.exists():
        shutil.rmtree(scene_dir)  # a half-written scene of ours from an interrupted prepare
    t = time.perf_counter()
    opts = ReaderOptions(kind=c.kind, masks=c.masks)
    if c.reader == "builtin":
        from ..synthetic.scenes import generate_scene

        generate_scene(scene_dir, c.kind or "object", c.views, c.size, c.size, progress=False, masks=c.masks)
    elif c.reader == "sfm":
        from ..sfm.prepare import SfmConfig, prepare

        prepare(src, scene_dir, SfmConfig(), opts)
    else:
        read_scene(c.reader, src, scene_dir, opts)
    return scene_dir, time.perf_counter() - t


def mesh_sanity(vertices_norm: np.ndarray, faces: np.ndarray, kind: str) -> dict[str, Any]:
    """Largest component's share of the faces, and the share of faces outside the region of interest."""
    from ..mesh.components import component_labels

    if len(faces) == 0:
        return {"faces": 0, "largest_component": 0.0, "outside_roi": 0.0, "components": 0}
    n, lab = component_labels(len(vertices_norm), faces)
    face_lab = lab[faces[:, 0]]
    counts = np.bincount(face_lab, minlength=n)
    cen = vertices_norm[faces].mean(1)
    outside = (np.abs(cen) > 1.0).any(1) if kind == "indoor" else np.linalg.norm(cen, axis=1) > 1.0
    return {"faces": int(len(faces)), "largest_component": float(counts.max() / len(faces)),
            "outside_roi": float(outside.mean()), "components": int((counts > 0).sum())}


def ground_truth_scores(run_dir: Path, scene) -> dict[str, Any]:
    """F1@0.01 and Chamfer (normalised units) against the scene's own mesh, for the synthetic entries: the
    real captures have none, and their PSNR is all the table can say."""
    gt = scene.gt_mesh_path()
    if gt is None or not Path(gt).is_file():
        return {}
    from ..evaluate.run_folder import evaluate_run

    m = evaluate_run(run_dir, thresholds=[0.01]).metrics
    return {"f1@0.01": float(m.at[0].f1), "chamfer": float(m.chamfer)}


def _signature(cfg: RealBenchConfig, tcfg, c: Capture) -> dict[str, Any]:
    # What made the numbers: a time target does not, and the builtin size fields left unset are what entries
    # cached before those fields existed ran with.
    cap = {k: v for k, v in asdict(c).items() if k != "budget_min" and not (k in ("views", "size") and v is None)}
    return {"capture": cap, "config": tcfg.to_dict(), "res": cfg.res}


def run_entry(cfg: RealBenchConfig, c: Capture) -> dict[str, Any]:
    from ..mesh.runs import mesh_run
    from ..mesh.ply import read_ply
    from ..report.mesh_view import save_mesh_beside_photo
    from ..scene.model import Scene
    from ..train import fit, resolve_config

    out = Path(cfg.out)
    tcfg = resolve_config(cfg.preset, cfg.profile, cfg.iters, cfg.overrides)
    sig = _signature(cfg, tcfg, c)
    res_path = out / "results" / f"{c.name}.json"
    if res_path.is_file():
        old = json.loads(res_path.read_text())
        from .signature import same_signature

        if same_signature(old.get("signature"), sig, "config"):
            return old
    if cfg.cached_only:
        return {"name": c.name, "not_run": True}
    console.rule(f"[bold]{c.name}[/]: {c.what}")
    t_all = time.perf_counter()
    scene_dir, t_prep = prepare_capture(c, Path(cfg.data), out)
    run_dir = out / "runs" / c.name
    resume = runs.checkpoint_path(run_dir).is_file()
    t = time.perf_counter()
    def header(c, step: int, dev: str, info: dict) -> None:
        console.print(f"{c.preset} / {c.profile}, {c.train.iters} iterations from step {step}, {dev}; images "
                      f"{info['images']}; background {c.render.background}: {info['background']}"
                      + (f"; appearance: {info['appearance']}" if "appearance" in info else "")
                      + (f"; capacity: {info['capacity']}" if "capacity" in info else "")
                      + (f"; masks: {info['masks']}" if "masks" in info else ""), highlight=False)

    r = fit(scene_dir, run_dir, tcfg, resume=resume, device=cfg.device, on_start=header)
    if r.status != "done":
        raise InputError(f"{run_dir}: fit ended with status {r.status!r} at step {r.step}")
    t_fit = time.perf_counter() - t
    t = time.perf_counter()
    mesh_path, mres = mesh_run(run_dir, res=cfg.res, device=cfg.device, uncertainty=False)
    t_mesh = time.perf_counter() - t
    scene = Scene.load(scene_dir)
    sanity = mesh_sanity(np.asarray(mres.vertices), np.asarray(mres.faces), scene.kind)
    dropped = int(mres.stats.get("faces_outside_roi", 0))  # unsupervised sheets the mesher cut away
    sanity["outside_roi"] = dropped / max(1, dropped + sanity["faces"])
    truth = ground_truth_scores(run_dir, scene) if sanity["faces"] else {}
    total_s = time.perf_counter() - t_all  # a resumed entry counts only this session's part
    test = scene.split_indices("test") or scene.split_indices("train")
    pic = None
    if sanity["faces"]:
        m = read_ply(mesh_path)
        fr = test[0]
        pic = save_mesh_beside_photo(m["vertices"], m["faces"], scene.frames[fr].camera, scene.load_image(fr),
                                     out / "pictures" / f"{c.name}.png",
                                     title=f"{c.name}: {tcfg.preset}, {tcfg.profile} profile, {r.step} it, held-out PSNR "
                                           + (f"{r.psnr_test:.1f} dB" if r.psnr_mask is None else
                                              f"{r.psnr_mask:.1f} dB in the masks ({r.psnr_test:.1f} all)"))
    info = runs.read_run_info(run_dir)
    result = {
        "name": c.name, "what": c.what, "kind": scene.kind, "masks": scene.has_masks(),
        "background": tcfg.render.background if tcfg.render.background != "auto" else
        json.loads((run_dir / runs.CONFIG).read_text())["render"]["background"],
        "views": len(scene.frames), "image": f"{scene.frames[0].camera.width}x{scene.frames[0].camera.height}",
        "psnr": r.psnr_test, "psnr_mask": r.psnr_mask, "iters": r.step, "s_per_it": info.get("s_per_it", r.s_per_it),
        "fit_s": float(info.get("train_wall_s", t_fit)),  # training only; a finished run reopened keeps its own
        "prepare_s": t_prep, "mesh_s": t_mesh, **sanity, **truth, "total_s": total_s, "resumed": resume,
        "budget_s": None if c.budget_min is None else 60.0 * c.budget_min, "warnings": r.warnings,
        "picture": None if pic is None else str(pic), "signature": sig, "when": time.strftime("%Y-%m-%d %H:%M"),
    }
    write_json(res_path, result)
    return result


def run_real_bench(cfg: RealBenchConfig) -> list[dict[str, Any]]:
    cfg.validate()
    results = [run_entry(cfg, capture(n)) for n in cfg.captures]
    if cfg.pictures is not None:  # cached entries too, so --cached --pictures refreshes a docs folder
        Path(cfg.pictures).mkdir(parents=True, exist_ok=True)
        for r in results:
            if r.get("picture") and Path(r["picture"]).is_file():
                shutil.copyfile(r["picture"], Path(cfg.pictures) / Path(r["picture"]).name)
    return results


def _row(r: dict[str, Any]) -> list[str]:
    from ..report.markdown import fmt

    if r.get("not_run"):
        return [r["name"]] + ["not run"] + [""] * (len(HEADERS) - 2)
    psnr = fmt(r["psnr"], 2) + ("" if r.get("psnr_mask") is None else f" ({r['psnr_mask']:.2f})")
    return [r["name"], r["kind"] + (", masks" if r["masks"] else ""), r["background"], r["image"], psnr,
            fmt(r.get("f1@0.01"), 3) if r.get("f1@0.01") is not None else "",
            f"{r['largest_component']:.1%}", f"{r['outside_roi']:.1%}", f"{r['faces']:,}", fmt(r["s_per_it"], 3),
            f"{r['fit_s'] / 60:.1f} min", _total(r), str(len(r.get("warnings", [])))]


def _total(r: dict[str, Any]) -> str:
    """Scene to scores, against the entry's target where it has one."""
    if r.get("total_s") is None:
        return ""
    cell = f"{r['total_s'] / 60:.1f} min"
    if r.get("budget_s"):
        held = "resumed" if r.get("resumed") else ("within" if r["total_s"] <= r["budget_s"] else "over")
        cell += f" ({held} {r['budget_s'] / 60:g})"
    return cell


HEADERS = ["capture", "kind", "background", "images", "held-out PSNR (in masks)", "F1@0.01 (own mesh)",
           "largest component", "cut outside ROI", "faces", "s/it", "fit", "total", "warnings"]


def rich_table(results: list[dict[str, Any]], console=None):
    """`console`: turn the table a column per capture where its row per capture is wider than that terminal."""
    from ..report.tables import result_table

    return result_table("neudon bench real", HEADERS, [_row(r) for r in results], left=4, console=console)


def markdown_section(results: list[dict[str, Any]], command: str) -> str:
    from ..report.machine import machine_info, machine_line
    from ..report.markdown import md_table

    lines = [f"Command: `{command}`; machine: {machine_line(machine_info())}; "
             f"date: {time.strftime('%Y-%m-%d')}.", "",
             md_table(HEADERS, [_row(r) for r in results], align_right_from=4)]
    for r in results:
        for w in r.get("warnings", []):
            lines.append(f"- {r['name']}: warning: {w}")
        if r.get("picture"):
            lines.append(f"- {r['name']}: ![{r['name']}](real/{Path(r['picture']).name})")
    return "\n".join(lines) + "\n"
