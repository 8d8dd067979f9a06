"""Tanks and Temples: a COLMAP model of the images plus the scene's `<Scene>_COLMAP_SfM.log` trajectory.

`neudon eval --protocol tnt` aligns a reconstruction by its camera trajectory, so the scene keeps both
trajectories in its folder: `trajectory.log` (our cameras, in the mesh's world frame, frames in name order)
and a copy of the given `*_COLMAP_SfM.log`; `source` names them and the T&T scene. Kind "outdoor".
"""

from __future__ import annotations

from pathlib import Path

from ...errors import InputError
from ..model import Scene
from .tntlog import read_log, write_log
from .colmap import find_images, find_model, load_reconstruction, reconstruction_to_scene
from .common import ReaderOptions, copy_file, require_dir

TRAJECTORY = "trajectory.log"


def find_sfm_log(path: Path) -> Path:
    logs = sorted(path.glob("*_COLMAP_SfM.log"))
    if not logs:
        raise InputError(f"{path}: no *_COLMAP_SfM.log trajectory in this folder")
    if len(logs) > 1:
        raise InputError(f"{path}: several *_COLMAP_SfM.log files ({', '.join(p.name for p in logs)})")
    return logs[0]


def read_tnt(path: Path, out: Path, opts: ReaderOptions | None = None) -> Scene:
    """A T&T scene folder (COLMAP model + images + SfM log) -> scene folder with both trajectories."""
    opts = opts or ReaderOptions()
    path = require_dir(Path(path), "Tanks and Temples scene folder")
    log = find_sfm_log(path)
    name = log.name[: -len("_COLMAP_SfM.log")]
    gt_traj = read_log(log)
    model_dir = find_model(path)
    rec = load_reconstruction(model_dir)
    if len(gt_traj) != rec.num_reg_images():
        raise InputError(f"{log}: {len(gt_traj)} poses but the COLMAP model has {rec.num_reg_images()} registered images")
    images = find_images(path, model_dir, opts)
    out = Path(out)
    copy_file(log, out / log.name)
    extras = {
        "path": str(path.resolve()),
        "model": str(model_dir.resolve()),
        "tnt_scene": name,
        "trajectory_log": TRAJECTORY,
        "colmap_sfm_log": log.name,
    }
    for key, fname in (("tnt_gt_points", f"{name}.ply"), ("tnt_crop", f"{name}.json"), ("tnt_alignment", f"{name}_trans.txt")):
        if (path / fname).is_file():
            extras[key] = str((path / fname).resolve())
    scene = reconstruction_to_scene(rec, images, out, opts, "tnt", "outdoor", extras, model_dir=model_dir)
    write_log(out / TRAJECTORY, [f.camera.c2w for f in scene.frames])
    return scene
