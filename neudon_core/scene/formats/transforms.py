"""transforms.json readers (instant-ngp, nerfstudio, NeRF-synthetic / Blender) and a nerfstudio-style writer.

The format: OpenGL camera-to-world `transform_matrix` per frame; intrinsics in a global block, per frame,
or as Blender's `camera_angle_x`. Distortion (k1 k2 k3 k4 p1 p2) is removed by undistortion so the scene is
pinhole; RGBA images give a mask from alpha and are composited on a background.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...atomic import write_json
from ...errors import InputError
from ...jsonfile import read_json
from ..conventions import opencv_to_opengl, opengl_to_opencv
from ..model import Camera, Frame, Scene, check_intrinsics
from .undistort import Lens, undistort, undistort_depth, undistorted_pinhole
from .common import (
    ReaderOptions,
    check_images,
    composite,
    confined_name,
    copy_file,
    finish_scene,
    orthonormal_c2w,
    require_count,
    run_tasks,
    scene_depth_name,
    scene_image_name,
    scene_mask_name,
    write_mask,
)

_INTR = ("fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "k3", "k4", "p1", "p2", "camera_model", "camera_angle_x", "camera_angle_y")
_TRY_EXTS = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")


@dataclass
class _Item:
    index: int
    src: Path
    mask_src: Path | None
    lens: Lens
    c2w: np.ndarray
    split: str
    name: str  # name inside images/ (relative to the source image root)
    depth_src: Path | None = None  # a depth map the source has (nerfstudio `depth_file_path`): kept for priors
    depth_unit: float = 1e-3  # world units per stored count (nerfstudio `depth_unit_scale_factor`, default mm)


def _load_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InputError(f"{path}: transforms file does not exist")
    d = read_json(path, "transforms file", expect=None)
    if not isinstance(d, dict) or not isinstance(d.get("frames"), list):
        raise InputError(f"{path}: not a transforms.json (no \"frames\" list)")
    return d


def _resolve(base: Path, rel: str) -> Path:
    p = base / rel
    if p.is_file() or p.suffix:
        return p
    for ext in _TRY_EXTS:  # Blender's file_path has no extension
        if p.with_suffix(ext).is_file():
            return p.with_suffix(ext)
    return p


def _lens(js: Path, i: int, g: dict[str, Any], fr: dict[str, Any], wh: tuple[int, int]) -> Lens:
    """Intrinsics of frame i: per-frame keys override the global block; Blender gives only angles."""
    v = {**{k: g[k] for k in _INTR if k in g}, **{k: fr[k] for k in _INTR if k in fr}}
    w, h = wh
    try:
        if "w" in v and "h" in v and (int(round(float(v["w"]))), int(round(float(v["h"])))) != (w, h):
            raise InputError(f"{js}: frame {i} image is {w}x{h} but the file says w={v['w']} h={v['h']}")
        if "fl_x" in v:
            fx = float(v["fl_x"])
            fy = float(v.get("fl_y", fx))
        elif "camera_angle_x" in v:
            fx = _focal_from_angle(w, v["camera_angle_x"], js, i)
            fy = _focal_from_angle(h, v["camera_angle_y"], js, i) if "camera_angle_y" in v else fx
        else:
            raise InputError(f"{js}: frame {i} has no focal length (fl_x or camera_angle_x)")
        model = str(v.get("camera_model", "OPENCV")).upper()
        if model in ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
            model = "OPENCV"
        lens = Lens(
            width=w, height=h, fx=fx, fy=fy, cx=float(v.get("cx", w / 2.0)), cy=float(v.get("cy", h / 2.0)), model=model,
            **{k: float(v.get(k, 0.0)) for k in ("k1", "k2", "k3", "k4", "p1", "p2")},
        )
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{js}: frame {i} has non-numeric or infinite intrinsics") from None
    if lens.model not in ("OPENCV", "FULL_OPENCV", "OPENCV_FISHEYE"):
        raise InputError(f"{js}: unsupported camera_model {lens.model!r} (OPENCV, OPENCV_FISHEYE and PINHOLE are)")
    vals = [lens.fx, lens.fy, lens.cx, lens.cy, lens.k1, lens.k2, lens.k3, lens.k4, lens.p1, lens.p2]
    if not np.isfinite(vals).all():
        raise InputError(f"{js}: frame {i} has NaN or infinite intrinsics or distortion")
    if not (lens.fx > 0 and lens.fy > 0):
        raise InputError(f"{js}: frame {i} has a non-positive focal length")
    check_intrinsics(w, h, lens.fx, lens.fy, lens.cx, lens.cy, f"{js}: frame {i}")
    if max(abs(lens.k1), abs(lens.k2), abs(lens.k3), abs(lens.k4)) > 10 or max(abs(lens.p1), abs(lens.p2)) > 1:
        raise InputError(f"{js}: frame {i} has implausible distortion (|k| <= 10 and |p| <= 1 expected; check the units)")
    return lens



def _focal_from_angle(size: int, angle: Any, js: Path, i: int) -> float:
    """Blender's field of view (radians) -> focal length in pixels."""
    a = float(angle)
    if not 0.0 < a < math.pi:
        raise InputError(f"{js}: frame {i} has a field of view of {a:g} rad (0 to pi expected)")
    return 0.5 * size / math.tan(0.5 * a)


def _collect(
    js: Path, d: dict[str, Any], split: str, image_root: Path, mask_root: Path, skip_bad: bool, first: int
) -> list[tuple[int, Path, Path | None, dict[str, Any], str]]:
    out = []
    for i, fr in enumerate(d["frames"]):
        if not isinstance(fr, dict) or "file_path" not in fr or "transform_matrix" not in fr:
            raise InputError(f"{js}: frame {i} needs \"file_path\" and \"transform_matrix\"")
        if skip_bad and fr.get("is_bad", False):
            continue
        src = _resolve(image_root, confined_name(str(fr["file_path"]), f"{js}: frame {i}"))
        if not src.is_file():
            raise InputError(f"{src}: image referenced by {js.name} (frame {i}) does not exist")
        m = None
        if fr.get("mask_path"):
            m = _resolve(mask_root, confined_name(str(fr["mask_path"]), f"{js}: frame {i}", "mask"))
            if not m.is_file():
                raise InputError(f"{m}: mask referenced by {js.name} (frame {i}) does not exist")
        if fr.get("depth_file_path"):
            dp = (js.parent / confined_name(str(fr["depth_file_path"]), f"{js}: frame {i}", "depth map"))
            if not dp.is_file():
                raise InputError(f"{dp}: depth map referenced by {js.name} (frame {i}) does not exist")
        split_i = fr.get("split", split) if fr.get("split") in ("train", "test") else split
        out.append((first + i, src, m, fr, split_i, js))
    return out


def read_transforms_files(
    out: Path,
    opts: ReaderOptions,
    files: list[tuple[Path, str]],
    reader: str,
    default_kind: str = "object",
    image_root: Path | None = None,
    mask_root: Path | None = None,
    skip_bad: bool = False,
    test_key: str | None = None,
    points: np.ndarray | None = None,
    gt_mesh_src: Path | None = None,
    extra_source: dict[str, Any] | None = None,
) -> Scene:
    """The shared core: `files` = [(json path, split)]; `test_key` names a list of test frames in the json."""
    out = Path(out)
    rows = []
    intr: dict[Path, dict[str, Any]] = {}
    for js, split in files:
        d = _load_json(js)
        root = image_root or js.parent
        rows += _collect(js, d, split, root, mask_root or root, skip_bad, len(rows))
        if test_key and isinstance(d.get(test_key), list):
            tf = [{**fr, "is_bad": False} for fr in d[test_key]]
            rows += _collect(js, {"frames": tf}, "test", root, mask_root or root, skip_bad, len(rows))
        intr.setdefault(js, {k: d[k] for k in (*_INTR, "depth_unit_scale_factor") if k in d})
        if points is None and d.get("ply_file_path"):
            if not isinstance(d["ply_file_path"], str):
                raise InputError(f"{js}: \"ply_file_path\" must be a file name")
            points = _read_points(js.parent / confined_name(d["ply_file_path"], js, "point cloud"))
    first_js = files[0][0]
    require_count(len(rows), first_js, "frames")

    # One global intrinsics block and no per-frame sizes: every image must have the same size.
    per_frame_size = any("w" in r[3] or "fl_x" in r[3] for r in rows)
    sizes = run_tasks(lambda r: check_images([r[1]])[0], rows, "checking images")
    if not per_frame_size:
        for r, wh in zip(rows, sizes):
            if wh != sizes[0]:
                raise InputError(
                    f"{r[1]}: image is {wh[0]}x{wh[1]} but {rows[0][1].name} is {sizes[0][0]}x{sizes[0][1]};"
                    f" {first_js.name} has one set of intrinsics for all images"
                )
    items = []
    for (idx, src, msrc, fr, split, js), wh in zip(rows, sizes):
        lens = _lens(js, idx, intr[js], fr, wh)
        c2w = opengl_to_opencv(orthonormal_c2w(fr["transform_matrix"], f"{js}: frame {idx}"))
        root = image_root or js.parent
        try:
            name = src.relative_to(root).as_posix()
        except ValueError:
            name = src.name
        dsrc = (js.parent / confined_name(str(fr["depth_file_path"]), js, "depth map")) if fr.get("depth_file_path") else None
        unit = _depth_unit(js, {**intr[js], **fr})
        items.append(_Item(idx, src, msrc, lens, c2w, split, name, dsrc, unit))
    names = [it.name for it in items]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"{first_js}: image {dup} appears twice")
    stems = [str(Path(n).with_suffix("")) for n in names]
    if len(set(stems)) != len(stems):  # a.png and a.webp: one picture in two formats, two poses for it
        dup = next(st for st in stems if stems.count(st) > 1)
        both = [n for n, st in zip(names, stems) if st == dup]
        raise InputError(f"{first_js}: {' and '.join(both)} look like one picture in two formats; keep one")

    frames = run_tasks(lambda it: _convert(it, out, opts), items, "writing images")
    src_info: dict[str, Any] = {"reader": reader, "path": [str(Path(f).resolve()) for f, _ in files]}
    if any(it.lens.distorted for it in items):
        src_info["undistorted"] = True
    if any(f.depth is not None for f in frames):
        src_info["depth"] = "z-depth per frame from the source's depth_file_path (world units; fit --priors depth)"
    if any(f.mask is not None for f in frames):
        src_info["mask_meaning"] = "foreground" if reader != "scannetpp" else "valid pixels"
    src_info.update(extra_source or {})
    gt = None
    if gt_mesh_src is not None:
        gt = "gt_mesh" + gt_mesh_src.suffix
        copy_file(gt_mesh_src, out / gt)
    fixed = any(f.split == "test" for f in frames) or any("split" in r[3] for r in rows)
    return finish_scene(
        out, frames, opts.scene_kind(default_kind), opts, points=points, source=src_info, gt_mesh=gt, splits_fixed=fixed
    )


def _convert(it: _Item, out: Path, opts: ReaderOptions) -> Frame:
    """Write one undistorted image (and mask) into the scene; returns its Frame."""
    import cv2

    from ..images import _imread, write_image

    w, h, fx, fy, cx, cy = undistorted_pinhole(it.lens)
    raw = _imread(it.src, cv2.IMREAD_UNCHANGED)
    has_alpha = raw.ndim == 3 and raw.shape[2] == 4
    mask_rel = None
    if not it.lens.distorted and not has_alpha:
        rel = scene_image_name(it.name)
        copy_file(it.src, out / rel)  # bit-exact copy when nothing changes
    else:
        if raw.dtype != np.uint8:
            raw = (raw.astype(np.float32) / np.iinfo(raw.dtype).max * 255.0 + 0.5).astype(np.uint8)
        if raw.ndim == 3:
            raw = raw[..., [2, 1, 0, 3]] if has_alpha else raw[..., ::-1]
        img = undistort(np.ascontiguousarray(raw), it.lens)
        if has_alpha:
            rgba = img.astype(np.float32) / 255.0
            mask_rel = scene_mask_name(it.name)
            write_mask(out / mask_rel, rgba[..., 3] > 0.5)
            img = composite(rgba, opts.background)
            rel = scene_image_name(it.name, ".png")
        else:
            rel = scene_image_name(it.name)
        write_image(out / rel, img)
    if it.mask_src is not None:
        from ..images import read_mask

        m = read_mask(it.mask_src)
        if m.shape != (it.lens.height, it.lens.width):
            raise InputError(f"{it.mask_src}: mask is {m.shape[1]}x{m.shape[0]}, its image {it.lens.width}x{it.lens.height}")
        m = undistort(m.astype(np.uint8) * 255, it.lens) > 127
        mask_rel = scene_mask_name(it.name)
        write_mask(out / mask_rel, m)
    depth_rel = _convert_depth(it, out) if it.depth_src is not None else None
    cam = Camera(width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy, c2w=it.c2w)
    return Frame(file=rel, camera=cam, mask=mask_rel, split=it.split, depth=depth_rel)


def _depth_unit(js: Path, v: dict[str, Any]) -> float:
    try:
        unit = float(v.get("depth_unit_scale_factor", 1e-3))
    except (TypeError, ValueError):
        unit = float("nan")
    if not (np.isfinite(unit) and unit > 0):
        raise InputError(f"{js}: depth_unit_scale_factor must be a positive number")
    return unit


def _convert_depth(it: _Item, out: Path) -> str:
    """The source's depth map as world-unit float32 z-depth at the (undistorted) image size.

    Phone captures (Polycam, Record3D) store LiDAR depth smaller than the photo: it is brought to the
    image size by nearest neighbour, as the undistortion is."""
    import cv2

    from ..images import read_source_depth, write_depth

    dep = read_source_depth(it.depth_src, it.depth_unit)
    if dep.shape != (it.lens.height, it.lens.width):
        if abs(dep.shape[1] / dep.shape[0] / (it.lens.width / it.lens.height) - 1.0) > 0.02:
            raise InputError(f"{it.depth_src}: depth map is {dep.shape[1]}x{dep.shape[0]}, its image "
                             f"{it.lens.width}x{it.lens.height} (another aspect ratio)")
        dep = cv2.resize(dep, (it.lens.width, it.lens.height), interpolation=cv2.INTER_NEAREST)
    dep = undistort_depth(dep, it.lens)
    rel = scene_depth_name(it.name)
    write_depth(out / rel, dep)
    return rel


def _read_points(path: Path) -> np.ndarray | None:
    if not path.is_file():
        return None
    import trimesh

    try:
        g = trimesh.load(path, process=False)
        return np.asarray(g.vertices, dtype=np.float64)
    except Exception:
        raise InputError(f"{path}: unreadable point cloud") from None


def find_transforms(path: Path) -> list[tuple[Path, str]]:
    """A transforms*.json file, or a folder with transforms.json or Blender's transforms_{train,test}.json."""
    path = Path(path)
    if path.is_file():
        return [(path, "train")]
    if not path.exists():
        raise InputError(f"{path}: does not exist")
    if (path / "transforms.json").is_file():
        return [(path / "transforms.json", "train")]
    if (path / "transforms_train.json").is_file():
        files = [(path / "transforms_train.json", "train")]
        if (path / "transforms_test.json").is_file():
            files.append((path / "transforms_test.json", "test"))
        return files
    raise InputError(f"{path}: no transforms.json or transforms_train.json in this folder")


def read_transforms(path: Path, out: Path, opts: ReaderOptions | None = None) -> Scene:
    """instant-ngp / nerfstudio / Blender transforms -> scene folder at `out` (kind "object" by default)."""
    opts = opts or ReaderOptions()
    files = find_transforms(path)
    first = _load_json(files[0][0])
    reader = "blender" if "camera_angle_x" in first and "fl_x" not in first else "transforms"
    return read_transforms_files(out, opts, files, reader, image_root=opts.images)


def export_transforms(scene: Scene, path: Path | None = None) -> Path:
    """Write the scene's cameras as a nerfstudio-style transforms.json (OpenGL c2w, per-frame intrinsics).

    Image paths are relative to the json's folder, which must hold the images (the reader refuses paths
    that climb out of it); the default is the scene folder. The world frame is the scene's own.
    """
    path = Path(path) if path is not None else scene.root / "transforms.json"
    if not scene.root.resolve().is_relative_to(path.parent.resolve()):
        raise InputError(f"{path}: a transforms.json must sit in the scene folder {scene.root} or above it (its image paths may not climb out)")
    frames = []
    for f in scene.frames:
        c = f.camera
        rel = os.path.relpath((scene.root / f.file).resolve(), path.parent.resolve())
        fr: dict[str, Any] = {
            "file_path": Path(rel).as_posix(),
            "transform_matrix": opencv_to_opengl(c.c2w).tolist(),
            "fl_x": c.fx, "fl_y": c.fy, "cx": c.cx, "cy": c.cy, "w": c.width, "h": c.height,
            "split": f.split,
        }
        if f.mask is not None:
            fr["mask_path"] = Path(os.path.relpath((scene.root / f.mask).resolve(), path.parent.resolve())).as_posix()
        frames.append(fr)
    return write_json(path, {"camera_model": "PINHOLE", "frames": frames})
