"""What every reader shares: options, input checks that name the bad file, image/mask copies, the final write.

Checks run before any output is written, so a bad input never leaves a half-made scene folder behind.
"""

from __future__ import annotations

import posixpath
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ...atomic import write_with
from ...errors import InputError
from ..images import IMAGE_EXTS, is_image_file
from ..model import KINDS, MAX_WORLD, Frame, Normalization, Scene
from ..normalize import NormalizeConfig, compute_normalization

IMAGES_DIR = "images"
MASKS_DIR = "masks"
DEPTH_DIR = "depth"
POINTS_FILE = "points.npy"
MIN_IMAGES = 3


@dataclass
class ReaderOptions:
    kind: str | None = None  # override the reader's default scene kind
    test_every: int = 8  # every N-th frame (0, N, 2N, ...) is held out as split "test"; 0 = none
    normalize: NormalizeConfig = field(default_factory=NormalizeConfig)
    background: str = "white"  # RGBA sources are composited on this ("white", "black")
    images: Path | None = None  # image folder when it is not where the format expects it
    masks: bool = True  # False: drop the source's masks (alpha stays composited), train as an unmasked capture
    bg_model: str | None = None  # background model recorded in scene.json for `fit` (none | constant | nerf++)
    appearance: str | None = None  # appearance model recorded for `fit` (codes | none); None: the reader's
    center: tuple | None = None  # the region of interest's centre in world units (None: estimated)
    radius: float | None = None  # its radius (objects: the unit sphere; indoor: the half side of the box)

    def scene_kind(self, default: str) -> str:
        k = self.kind or default
        if k not in KINDS:
            raise InputError(f"unknown scene kind {k!r} (expected one of {', '.join(KINDS)})")
        return k


def assign_splits(n: int, test_every: int) -> list[str]:
    """Deterministic hold-out (LLFF convention: frames 0, N, 2N, ... are test); always keeps training views."""
    if test_every < 0:
        raise InputError(f"--test-every must be >= 0, got {test_every}")
    if test_every == 0 or n < 2:
        return ["train"] * n
    splits = ["test" if i % test_every == 0 else "train" for i in range(n)]
    return splits if "train" in splits else ["train"] * n


def require_dir(path: Path, what: str = "folder") -> Path:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: {what} does not exist")
    if not path.is_dir():
        raise InputError(f"{path}: expected a {what}, found a file")
    return path


def list_images(folder: Path) -> list[Path]:
    """Image files of a folder (sorted by name); errors for a missing, empty or image-less folder."""
    folder = require_dir(folder, "image folder")
    entries = [p for p in folder.iterdir() if not p.name.startswith(".")]
    if not entries:
        raise InputError(f"{folder}: image folder is empty")
    imgs = sorted((p for p in entries if is_image_file(p)), key=lambda p: p.name)
    if not imgs:
        raise InputError(f"{folder}: no image files (looked for {', '.join(IMAGE_EXTS)})")
    return imgs


def decode_check(path: Path) -> tuple[int, int]:
    """Decode the whole file (a truncated JPEG still opens, only a full decode finds it); returns (w, h)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: image file is missing")
    if path.suffix.lower() == ".exr":
        from ..images import _imread

        img = _imread(path, -1)
        return int(img.shape[1]), int(img.shape[0])
    try:
        from PIL import Image, ImageFile

        ImageFile.LOAD_TRUNCATED_IMAGES = False
        with Image.open(path) as im:
            im.load()
            return int(im.width), int(im.height)
    except Exception as e:  # PIL raises many types for broken files
        raise InputError(f"{path}: unreadable or truncated image ({type(e).__name__})") from None


def check_images(paths: Sequence[Path], same_size: bool = False, why: str = "") -> list[tuple[int, int]]:
    """Fully decode every image; optionally require one size (formats with one global intrinsics block)."""
    sizes = []
    for p in paths:
        wh = decode_check(p)
        if same_size and sizes and wh != sizes[0]:
            raise InputError(
                f"{p}: image is {wh[0]}x{wh[1]} but {paths[0].name} is {sizes[0][0]}x{sizes[0][1]}{why}"
            )
        sizes.append(wh)
    return sizes


def require_count(n: int, where: Path, what: str = "images") -> None:
    if n < MIN_IMAGES:
        raise InputError(f"{where}: only {n} {what}, at least {MIN_IMAGES} are needed")


def copy_file(src: Path, dst: Path) -> Path:
    """Atomic copy (a crash never leaves a truncated image in the scene)."""
    if Path(src).resolve() == Path(dst).resolve():
        return Path(dst)
    return write_with(dst, lambda tmp: shutil.copyfile(src, tmp))


def write_mask(dst: Path, mask: np.ndarray) -> Path:
    from ..images import write_image

    return write_image(Path(dst), (np.asarray(mask, dtype=bool).astype(np.uint8) * 255))


def composite(rgba: np.ndarray, background: str) -> np.ndarray:
    """RGBA float -> RGB on a constant background (NeRF-synthetic convention: white)."""
    bg = {"white": 1.0, "black": 0.0}.get(background)
    if bg is None:
        raise InputError(f"unknown background {background!r} (expected white or black)")
    a = rgba[..., 3:4]
    return rgba[..., :3] * a + bg * (1.0 - a)


_DRIVE = re.compile(r"^[A-Za-z]:")


def confined_name(name: str, where: Path | str, what: str = "image") -> str:
    """`name` as a clean relative posix path that cannot leave its folder, or a one-line refusal.

    Why: names come from dataset files (transforms.json file_path, COLMAP images.bin); an absolute path or a
    `..` that climbs out would make prepare read from, and write over, files outside the dataset and the
    output folder (PEP 706's tarfile "data" filter is the model). `a/../b` stays allowed: it normalises inside.
    """
    text = str(name).replace("\\", "/")
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in text):
        raise InputError(f"{where}: {what} path {name!r} contains control characters; refusing it")
    norm = posixpath.normpath(text) if text else ""
    if not text or text.startswith("/") or _DRIVE.match(text) or norm == ".." or norm.startswith("../") or norm == ".":
        raise InputError(f"{where}: {what} path {name!r} is absolute or leaves its folder; refusing it")
    return norm


def scene_image_name(name: str, ext: str | None = None, where: Path | str = "dataset") -> str:
    """Relative path inside the scene for an image called `name` in the source (sub-folders kept)."""
    p = Path(confined_name(name, where))
    if ext is not None:
        p = p.with_suffix(ext)
    return (Path(IMAGES_DIR) / p).as_posix()


def scene_mask_name(name: str, where: Path | str = "dataset") -> str:
    return (Path(MASKS_DIR) / Path(confined_name(name, where, "mask")).with_suffix(".png")).as_posix()


def scene_depth_name(name: str, where: Path | str = "dataset") -> str:
    return (Path(DEPTH_DIR) / Path(confined_name(name, where, "depth")).with_suffix(".npy")).as_posix()


def user_normalization(opts: ReaderOptions, given: Normalization | None, kind: str, frames: list[Frame],
                       points: np.ndarray | None) -> Normalization:
    """--center / --radius, each falling back to the estimate (or the source's own) when not given."""
    import math

    base = given or compute_normalization(kind, [f.camera for f in frames], points, opts.normalize)
    center = np.asarray(opts.center if opts.center is not None else base.center, dtype=np.float64)
    radius = float(opts.radius) if opts.radius is not None else 1.0 / base.scale
    if center.shape != (3,) or not np.isfinite(center).all():
        raise InputError(f"--center must be three finite numbers x,y,z, got {opts.center!r}")
    if not (math.isfinite(radius) and radius > 0):
        raise InputError(f"--radius must be a positive number, got {opts.radius!r}")
    return Normalization(center=center, scale=1.0 / radius)


def _frame_roi(out: Path, frames: list[Frame], kind: str, n: Normalization, opts: ReaderOptions,
               src: dict[str, Any]) -> Normalization:
    """An unmasked object in a real surrounding gets the sphere that holds the photos' frame at its depth
    (normalize.grow_to_frame); on a plain backdrop the fit's constant background already explains the rest."""
    from ..backdrop import plain_backdrop  # the same test the fit's background choice makes
    from ..normalize import grow_to_frame

    probe = Scene(root=Path(out), frames=frames, kind=kind, normalization=n)
    if not probe.split_indices("train"):
        return n  # nothing to look at; the scene's validation names the problem
    plain, _, share = plain_backdrop(probe)
    grown = None if plain else grow_to_frame(n, [f.camera for f in frames], opts.normalize)
    if grown is None:
        return n
    src["region_of_interest"] = (f"sphere around what the views centre on, grown from radius {1.0 / n.scale:.4g} to "
                                 f"{1.0 / grown.scale:.4g} to hold the photos' frame at its depth (no masks, image "
                                 f"borders {share:.0%} plain: a real surrounding)")
    return grown


def finish_scene(
    out: Path,
    frames: list[Frame],
    kind: str,
    opts: ReaderOptions,
    points: np.ndarray | None = None,
    normalization: Normalization | None = None,
    source: dict[str, Any] | None = None,
    gt_mesh: str | None = None,
    splits_fixed: bool = False,
    appearance: str | None = None,
) -> Scene:
    """Assign splits (unless the source set them), normalise, validate and write scene.json atomically.

    `appearance`: the reader's choice where it knows the capture's lighting (DTU: one fixed lighting, so
    none); `--appearance` at prepare (opts) wins."""
    if not splits_fixed:
        for f, s in zip(frames, assign_splits(len(frames), opts.test_every)):
            f.split = s
    if not opts.masks:
        for f in frames:
            if f.mask is not None and (Path(out) / f.mask).is_file():
                (Path(out) / f.mask).unlink()
            f.mask = None
        md = Path(out) / MASKS_DIR
        if md.is_dir() and not any(md.rglob("*.*")):
            shutil.rmtree(md)
    src = dict(source or {})
    if opts.center is not None or opts.radius is not None:
        normalization = user_normalization(opts, normalization, kind, frames, points)
        src["region_of_interest"] = "set by the user (--center / --radius)"
    if normalization is None:
        if kind in ("indoor", "outdoor") and (points is None or len(points) < opts.normalize.min_points):
            from ..triangulate import triangulate_posed

            points = triangulate_posed(Path(out), frames)  # a room's extent is not in its cameras
            src["points_from"] = "triangulated from the known poses (scene.triangulate)"
        normalization = compute_normalization(kind, [f.camera for f in frames], points, opts.normalize)
        if kind == "object" and opts.normalize.frame_roi and all(f.mask is None for f in frames):
            normalization = _frame_roi(out, frames, kind, normalization, opts, src)
    points_rel = None
    if points is not None:
        src.setdefault("num_points", int(len(points)))
        if len(points):  # kept for the sparse-point SDF loss (Geo-NeuS)
            from ...atomic import write_npy

            points_rel = POINTS_FILE
            write_npy(Path(out) / points_rel, np.asarray(points, dtype=np.float64).reshape(-1, 3))
    scene = Scene(root=Path(out), frames=frames, kind=kind, normalization=normalization, gt_mesh=gt_mesh, source=src,
                  background=opts.bg_model, appearance=opts.appearance or appearance, points=points_rel)
    scene.save()
    return scene



def run_tasks(fn, items: Sequence[Any], desc: str, workers: int = 2) -> list[Any]:
    """Map `fn` over `items` with a rich bar; a few threads because decoding / remapping release the GIL."""
    from concurrent.futures import ThreadPoolExecutor

    from ...progress import make_progress

    out: list[Any] = [None] * len(items)
    with make_progress(transient=True) as prog, ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        task = prog.add_task(desc, total=len(items), status="")
        futs = {pool.submit(fn, it): i for i, it in enumerate(items)}
        from concurrent.futures import as_completed

        for fut in as_completed(futs):
            out[futs[fut]] = fut.result()  # re-raises the first InputError with its message
            prog.advance(task)
    return out


def orthonormal_c2w(m: Any, where: str) -> np.ndarray:
    """4x4 c2w with its rotation snapped to the nearest rotation (float32 sources drift by ~1e-7)."""
    from ..conventions import as_4x4

    try:
        c2w = as_4x4(np.asarray(m, dtype=np.float64))
    except (ValueError, TypeError, OverflowError):
        raise InputError(f"{where}: pose is not a 3x4 or 4x4 matrix") from None
    if not np.all(np.isfinite(c2w)):
        raise InputError(f"{where}: pose has non-finite values")
    if np.abs(c2w[:3, 3]).max() > MAX_WORLD:
        raise InputError(f"{where}: pose translation {c2w[:3, 3].tolist()} is implausibly large (|t| <= {MAX_WORLD:g})")
    R = c2w[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) <= 0:
        raise InputError(f"{where}: pose rotation is not orthonormal (scaled or mirrored poses are not supported)")
    u, _, vt = np.linalg.svd(R)
    c2w[:3, :3] = u @ vt
    c2w[3] = [0.0, 0.0, 0.0, 1.0]
    return c2w
