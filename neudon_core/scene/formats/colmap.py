"""COLMAP models (binary or text, through pycolmap) -> scene folder, and the scene -> COLMAP model writer.

COLMAP stores world-to-camera poses (cam_from_world) in OpenCV axes; non-pinhole cameras are undistorted
with COLMAP's own undistorter so the scene is pinhole. The (undistorted) model is kept in `SCENE/sparse/`
because later steps (normalisation, depth priors, checks) want the sparse points.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import InputError
from ..conventions import as_4x4, c2w_to_w2c, w2c_to_c2w
from ..model import Camera, Frame, Scene
from .colmap_bounds import check_binary_model
from .common import (
    ReaderOptions,
    check_images,
    confined_name,
    copy_file,
    finish_scene,
    require_count,
    require_dir,
    run_tasks,
    scene_image_name,
)

PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
SPARSE_DIR = "sparse"


def _is_model_dir(p: Path) -> bool:
    return p.is_dir() and any((p / f"cameras.{e}").is_file() for e in ("bin", "txt"))


def load_reconstruction(model_dir: Path):
    import pycolmap

    model_dir = Path(model_dir)
    for part in ("cameras", "images", "points3D"):
        if not any((model_dir / f"{part}.{e}").is_file() for e in ("bin", "txt")):
            raise InputError(f"{model_dir}: COLMAP model is incomplete ({part}.bin / {part}.txt missing)")
    check_binary_model(model_dir)  # before pycolmap, which trusts every count
    try:
        return pycolmap.Reconstruction(str(model_dir))
    except Exception as e:  # pycolmap raises RuntimeError / ValueError with C++ messages
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{model_dir}: unreadable COLMAP model ({msg})") from None


def find_model(path: Path) -> Path:
    """The model folder under `path`: itself, sparse/, sparse/<k> (largest of several), colmap/sparse/0 ..."""
    path = require_dir(path, "COLMAP folder")
    if _is_model_dir(path):
        return path
    for base in (path / "sparse", path / "colmap" / "sparse", path / "colmap", path / "dslr" / "colmap"):
        if _is_model_dir(base):
            return base
        if base.is_dir():
            subs = sorted(p for p in base.iterdir() if _is_model_dir(p))
            if subs:
                return max(subs, key=lambda p: load_reconstruction(p).num_reg_images())
    raise InputError(f"{path}: no COLMAP model found (looked for cameras.bin/.txt in ., sparse/, sparse/*/)")


def find_images(path: Path, model_dir: Path, opts: ReaderOptions) -> Path:
    if opts.images is not None:
        return require_dir(opts.images, "image folder")
    for c in (Path(path) / "images", model_dir.parent / "images", model_dir.parent.parent / "images"):
        if c.is_dir():
            return c
    raise InputError(f"{path}: no images/ folder next to the COLMAP model (pass --images DIR)")


def _undistort_model(model_dir: Path, images_dir: Path, work: Path) -> tuple[Any, Path]:
    """COLMAP's undistorter on the whole model: pinhole cameras, undistorted images and 2-D points."""
    import pycolmap

    pycolmap.undistort_images(output_path=str(work), input_path=str(model_dir), image_path=str(images_dir))
    return load_reconstruction(work / "sparse"), work / "images"


def reconstruction_to_scene(
    rec: Any,
    images_dir: Path,
    out: Path,
    opts: ReaderOptions,
    reader: str = "colmap",
    default_kind: str = "object",
    source: dict[str, Any] | None = None,
    model_dir: Path | None = None,
) -> Scene:
    """A pycolmap Reconstruction + its images -> scene folder (undistorting first when needed)."""
    out = Path(out)
    ids = sorted(rec.reg_image_ids(), key=lambda i: rec.images[i].name)
    require_count(len(ids), model_dir or images_dir, "registered images in the COLMAP model")
    for i in ids:  # names from a model file: none may climb out of the image folder
        confined_name(rec.images[i].name, (model_dir or images_dir), f"image {i}")
    missing = [rec.images[i].name for i in ids if not (images_dir / rec.images[i].name).is_file()]
    if missing:
        raise InputError(f"{images_dir / missing[0]}: image referenced by the COLMAP model does not exist")
    src_info: dict[str, Any] = {"reader": reader, **(source or {})}
    with tempfile.TemporaryDirectory(prefix="neudon-undistort-") as tmp:
        if any(c.model.name not in PINHOLE_MODELS for c in rec.cameras.values()):
            if model_dir is None:
                model_dir = Path(tmp) / "model"
                model_dir.mkdir()
                rec.write_binary(str(model_dir))
            rec, images_dir = _undistort_model(model_dir, images_dir, Path(tmp) / "undistorted")
            ids = sorted(rec.reg_image_ids(), key=lambda i: rec.images[i].name)
            src_info["undistorted"] = True
        frames = run_tasks(lambda i: _frame(rec, i, images_dir, out), ids, "copying images")
        write_model(rec, out / SPARSE_DIR)
    src_info["sparse"] = SPARSE_DIR
    src_info["mean_reprojection_error"] = float(rec.compute_mean_reprojection_error())
    points = np.array([p.xyz for p in rec.points3D.values()], dtype=np.float64).reshape(-1, 3)
    return finish_scene(out, frames, opts.scene_kind(default_kind), opts, points=points, source=src_info)


def _frame(rec: Any, image_id: int, images_dir: Path, out: Path) -> Frame:
    im = rec.images[image_id]
    cam = rec.cameras[im.camera_id]
    name = confined_name(im.name, images_dir, f"image {image_id}")
    src = images_dir / name
    (w, h), = check_images([src])
    if (w, h) != (cam.width, cam.height):
        raise InputError(f"{src}: image is {w}x{h} but its COLMAP camera {cam.camera_id} is {cam.width}x{cam.height}")
    K = cam.calibration_matrix()
    c2w = w2c_to_c2w(as_4x4(im.cam_from_world().matrix()))
    rel = scene_image_name(name)
    copy_file(src, out / rel)
    camera = Camera(width=w, height=h, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], c2w=c2w)
    return Frame(file=rel, camera=camera)


def write_model(rec: Any, folder: Path, text: bool = False) -> Path:
    """Write a model folder as a whole: into a temp sibling first, then swapped in."""
    import shutil

    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-", dir=folder.parent))
    try:
        (rec.write_text if text else rec.write_binary)(str(tmp))
        if folder.exists():
            shutil.rmtree(folder)
        tmp.rename(folder)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return folder


def read_colmap(path: Path, out: Path, opts: ReaderOptions | None = None) -> Scene:
    """A COLMAP project (model folder + images/) -> scene folder (kind "object" unless --kind says otherwise)."""
    opts = opts or ReaderOptions()
    model_dir = find_model(Path(path))
    images_dir = find_images(Path(path), model_dir, opts)
    rec = load_reconstruction(model_dir)
    src = {"path": str(Path(path).resolve()), "model": str(model_dir.resolve())}
    return reconstruction_to_scene(rec, images_dir, out, opts, "colmap", "object", src, model_dir=model_dir)


def scene_to_reconstruction(scene: Scene, with_points: bool = True):
    """The scene's cameras (world frame) as a pycolmap Reconstruction: one PINHOLE camera per frame.

    Image names are the frames' paths relative to `SCENE/images/`, so `read_colmap(model, images=SCENE/images)`
    reads it back. With `with_points`, the scene's own sparse points (if any) come along without tracks.
    """
    import pycolmap

    rec = pycolmap.Reconstruction()
    for i, f in enumerate(scene.frames, start=1):
        c = f.camera
        rec.add_camera_with_trivial_rig(
            pycolmap.Camera(model="PINHOLE", width=c.width, height=c.height, params=[c.fx, c.fy, c.cx, c.cy], camera_id=i)
        )
        p = Path(f.file)
        name = p.relative_to("images").as_posix() if p.parts and p.parts[0] == "images" else p.as_posix()
        im = pycolmap.Image(name=name, camera_id=i, image_id=i)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(c2w_to_w2c(c.c2w)[:3]))
    sparse = scene.root / str(scene.source.get("sparse", SPARSE_DIR))
    if with_points and _is_model_dir(sparse):
        for p in load_reconstruction(sparse).points3D.values():
            rec.add_point3D(p.xyz, pycolmap.Track(), p.color)
    return rec


def export_colmap(scene: Scene, folder: Path, text: bool = False) -> Path:
    """Write the scene's cameras as a COLMAP model (binary, or text with `text=True`) into `folder`."""
    return write_model(scene_to_reconstruction(scene), Path(folder), text=text)
