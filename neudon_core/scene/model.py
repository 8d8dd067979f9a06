"""The scene model: posed, undistorted pinhole images plus a normalisation, stored as `scene.json`.

Conventions (documented once, used everywhere):
- `c2w` is camera-to-world in the input's *world* frame, OpenCV camera axes (x right, y down, z forward).
- Intrinsics are pinhole after undistortion, in pixels of the stored image; pixel centres at +0.5.
- Normalisation: x_norm = (x_world - center) * scale maps the region of interest into the unit sphere
  (objects, outdoor foreground) or the [-1, 1]^3 box (indoor). Meshes are written back in world units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..atomic import write_json
from ..errors import InputError
from ..jsonfile import read_json

SCENE_FILE = "scene.json"
FORMAT = "neudon-scene"
VERSION = 1
SceneKind = Literal["object", "indoor", "outdoor"]
KINDS = ("object", "indoor", "outdoor")
MAX_WORLD = 1e9  # |camera position| in world units beyond which a pose is a unit or parsing error
MAX_NORMALIZED = 1e4  # the same in normalised units (the region of interest is the unit sphere)
FOCAL_RANGE = (1e-2, 1e3)  # focal length / longest image side: fields of view from ~179 deg to ~0.06 deg
BACKGROUND_MODELS = ("none", "constant", "nerf++")  # what `fit` puts behind the surface (train.backgrounds)
APPEARANCE_MODELS = ("codes", "none")  # per-image appearance codes, or one appearance (train.appearance)


@dataclass
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    c2w: np.ndarray  # 4x4, OpenCV axes, world frame

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def center(self) -> np.ndarray:
        return self.c2w[:3, 3].copy()

    @property
    def w2c(self) -> np.ndarray:
        from .conventions import c2w_to_w2c

        return c2w_to_w2c(self.c2w)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N,3) -> pixel coordinates (N,2) and depth along the optical axis (N,)."""
        p = np.asarray(points, dtype=np.float64)
        w2c = self.w2c
        pc = p @ w2c[:3, :3].T + w2c[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * pc[:, 0] / z + self.cx
            v = self.fy * pc[:, 1] / z + self.cy
        return np.stack([u, v], axis=1), z

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
            "c2w": np.asarray(self.c2w, dtype=np.float64).tolist(),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Camera":
        return Camera(
            width=int(d["width"]),
            height=int(d["height"]),
            fx=float(d["fx"]),
            fy=float(d["fy"]),
            cx=float(d["cx"]),
            cy=float(d["cy"]),
            c2w=np.asarray(d["c2w"], dtype=np.float64),
        )


@dataclass
class Frame:
    file: str  # relative to the scene folder
    camera: Camera
    mask: str | None = None  # relative path of a single-channel mask (nonzero = foreground)
    split: str = "train"  # "train" or "test" (held-out views for PSNR / previews)
    depth: str | None = None  # relative path of a float32 .npy z-depth map in world units (0 = no value)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"file": self.file, **self.camera.to_dict(), "split": self.split}
        if self.mask is not None:
            d["mask"] = self.mask
        if self.depth is not None:
            d["depth"] = self.depth
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Frame":
        return Frame(file=str(d["file"]), camera=Camera.from_dict(d), mask=d.get("mask"), split=d.get("split", "train"),
                     depth=d.get("depth"))


@dataclass
class Normalization:
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def to_normalized(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - self.center) * self.scale

    def to_world(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float64) / self.scale + self.center

    @property
    def matrix(self) -> np.ndarray:
        """4x4 similarity mapping world -> normalised coordinates."""
        m = np.eye(4) * self.scale
        m[3, 3] = 1.0
        m[:3, 3] = -self.center * self.scale
        return m

    def c2w_normalized(self, c2w: np.ndarray) -> np.ndarray:
        """Camera-to-world expressed in the normalised frame (rotation unchanged)."""
        out = np.asarray(c2w, dtype=np.float64).copy()
        out[:3, 3] = self.to_normalized(out[:3, 3])
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"center": np.asarray(self.center, dtype=np.float64).tolist(), "scale": float(self.scale)}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "Normalization":
        return Normalization(center=np.asarray(d["center"], dtype=np.float64), scale=float(d["scale"]))


@dataclass
class Scene:
    root: Path
    frames: list[Frame]
    kind: str = "object"
    normalization: Normalization = field(default_factory=Normalization)
    gt_mesh: str | None = None  # relative path, world frame
    source: dict[str, Any] = field(default_factory=dict)  # where it came from (reader, paths, extras)
    background: str | None = None  # a background model chosen at prepare time; None: fit decides
    appearance: str | None = None  # codes | none, chosen at prepare time (fixed lighting: none); None: codes
    downscale: int = 1  # images are read at 1/downscale of their stored size (never saved: a view of the scene)
    points: str | None = None  # relative path of the sparse points (float64 .npy, world units) prepare kept

    # ---- access -------------------------------------------------------------------------------
    @property
    def path(self) -> Path:
        return self.root / SCENE_FILE

    def image_path(self, i: int) -> Path:
        return self.root / self.frames[i].file

    def mask_path(self, i: int) -> Path | None:
        m = self.frames[i].mask
        return None if m is None else self.root / m

    def gt_mesh_path(self) -> Path | None:
        return None if self.gt_mesh is None else self.root / self.gt_mesh

    def split_indices(self, split: str) -> list[int]:
        return [i for i, f in enumerate(self.frames) if f.split == split]

    def load_image(self, i: int) -> np.ndarray:
        """RGB float32 HxWx3 in [0, 1] (at the camera's size: area-averaged when downscaled)."""
        from .images import read_rgb, resize_area

        img = read_rgb(self.image_path(i))
        return img if self.downscale == 1 else resize_area(img, self.frames[i].camera.width, self.frames[i].camera.height)

    def load_mask(self, i: int) -> np.ndarray | None:
        """Boolean HxW foreground mask, or None."""
        p = self.mask_path(i)
        if p is None:
            return None
        from .images import read_mask, resize_area

        m = read_mask(p)
        if self.downscale == 1:
            return m
        c = self.frames[i].camera
        return resize_area(m.astype(np.float32), c.width, c.height) > 0.5

    def depth_path(self, i: int) -> Path | None:
        p = self.frames[i].depth
        return None if p is None else self.root / p

    def load_depth(self, i: int) -> np.ndarray | None:
        """z-depth along the optical axis, world units, HxW float32 at the camera's size; 0 where unknown.

        Downscaled by the median of each block's valid values: averaging across an occlusion edge would
        invent depths that lie on no surface."""
        p = self.depth_path(i)
        if p is None:
            return None
        from .images import read_depth

        dep = read_depth(p)
        c = self.frames[i].camera
        if self.downscale == 1 or dep.shape == (c.height, c.width):
            return dep
        f = self.downscale
        blk = dep[: c.height * f, : c.width * f].reshape(c.height, f, c.width, f).transpose(0, 2, 1, 3).reshape(c.height, c.width, f * f)
        blk = np.where(blk > 0, blk, np.nan)
        with np.errstate(all="ignore"):
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(blk, axis=-1)
        return np.nan_to_num(med, nan=0.0).astype(np.float32)

    def load_points(self) -> np.ndarray | None:
        """(N, 3) sparse SfM / triangulated points in world units, or None (Geo-NeuS's SDF supervision)."""
        if self.points is None:
            return None
        p = self.root / self.points
        try:
            pts = np.load(p, allow_pickle=False)
        except FileNotFoundError:
            raise InputError(f"{p}: points file is missing") from None
        except Exception:
            raise InputError(f"{p}: unreadable points file") from None
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"{p}: points must be an (N, 3) array, got {pts.shape}")
        return pts[np.all(np.isfinite(pts), axis=1)].astype(np.float64)

    def has_depth(self, split: str = "train") -> bool:
        idx = self.split_indices(split)
        return bool(idx) and all(self.frames[i].depth is not None for i in idx)

    def downscaled(self, factor: int) -> "Scene":
        """The same scene seen at 1/factor of the image size (intrinsics scaled, pixel centres kept at +0.5).

        Why: training pixels live in memory and each step sees 512 of them; a 12 MP capture on a CPU is
        ~7 GB and every pixel is visited a handful of times at most, so detail finer than that is never learned.
        """
        factor = int(factor)
        if factor <= 1:
            return self
        frames = []
        for f in self.frames:
            c = f.camera
            w, h = max(1, c.width // factor), max(1, c.height // factor)
            sx, sy = w / c.width, h / c.height
            cam = Camera(w, h, c.fx * sx, c.fy * sy, c.cx * sx, c.cy * sy, c.c2w.copy())
            frames.append(Frame(file=f.file, camera=cam, mask=f.mask, split=f.split, depth=f.depth))
        return Scene(root=self.root, frames=frames, kind=self.kind, normalization=self.normalization,
                     gt_mesh=self.gt_mesh, source=self.source, background=self.background,
                     appearance=self.appearance, downscale=self.downscale * factor, points=self.points)

    def has_masks(self, split: str = "train") -> bool:
        idx = self.split_indices(split)
        return bool(idx) and all(self.frames[i].mask is not None for i in idx)

    def camera_centers(self) -> np.ndarray:
        return np.stack([f.camera.center for f in self.frames])

    # ---- io -----------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "kind": self.kind,
            "normalization": self.normalization.to_dict(),
            "gt_mesh": self.gt_mesh,
            "source": self.source,
            **({"background": self.background} if self.background is not None else {}),
            **({"appearance": self.appearance} if self.appearance is not None else {}),
            **({"points": self.points} if self.points is not None else {}),
            "frames": [f.to_dict() for f in self.frames],
        }

    def save(self) -> Path:
        """Write `scene.json` atomically (validating first, so no broken scene is ever written)."""
        if self.downscale != 1:
            raise InputError(f"{self.path}: a downscaled view of a scene is not saved (it would shrink the cameras)")
        validate(self, check_files=True)
        return write_json(self.path, self.to_dict())

    @staticmethod
    def load(path: str | Path, check_files: bool = True) -> "Scene":
        """Load and validate a scene folder (or its scene.json)."""
        path = Path(path)
        root = path.parent if path.name == SCENE_FILE else path
        sj = root / SCENE_FILE
        if not root.exists():
            raise InputError(f"{root}: scene folder does not exist")
        if not sj.is_file():
            raise InputError(f"{sj}: no scene.json (create one with `neudon prepare`)")
        d = read_json(sj, "scene file", expect=None)
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise InputError(f"{sj}: not a neudon scene file (missing \"format\": \"{FORMAT}\")")
        try:
            scene = Scene(
                root=root,
                frames=[Frame.from_dict(f) for f in d["frames"]],
                kind=d.get("kind", "object"),
                normalization=Normalization.from_dict(d["normalization"]),
                gt_mesh=d.get("gt_mesh"),
                source=d.get("source", {}),
                background=d.get("background"),
                appearance=d.get("appearance"),
                points=d.get("points"),
            )
        except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as e:
            raise InputError(f"{sj}: malformed scene ({type(e).__name__}: {str(e)[:120]})") from None
        validate(scene, check_files=check_files)
        return scene


def check_intrinsics(width: int, height: int, fx: float, fy: float, cx: float, cy: float, where: str) -> None:
    """Focal lengths and principal point a camera can have; a unit or parsing error is named here, not as NaNs
    in training (a 1e-300 px focal length renders every ray parallel)."""
    side = max(width, height)
    lo, hi = FOCAL_RANGE
    for name, v in (("fx", fx), ("fy", fy)):
        if not lo * side <= v <= hi * side:
            raise InputError(f"{where}: implausible focal length {name} = {v:g} px for a {width}x{height} image "
                             f"({lo:g} to {hi:g} x the longest side expected; check the units)")
    if not (-width <= cx <= 2 * width and -height <= cy <= 2 * height):
        raise InputError(f"{where}: implausible principal point ({cx:g}, {cy:g}) for a {width}x{height} image")


def validate(scene: Scene, check_files: bool = True) -> None:
    """Raise InputError naming the file and problem for anything training could trip over later."""
    sj = scene.root / SCENE_FILE
    if scene.kind not in KINDS:
        raise InputError(f"{sj}: unknown scene kind {scene.kind!r} (expected one of {', '.join(KINDS)})")
    if len(scene.frames) == 0:
        raise InputError(f"{sj}: the scene has no images")
    if scene.background is not None and scene.background not in BACKGROUND_MODELS:
        raise InputError(f"{sj}: unknown background {scene.background!r} (expected one of {', '.join(BACKGROUND_MODELS)})")
    if scene.appearance is not None and scene.appearance not in APPEARANCE_MODELS:
        raise InputError(f"{sj}: unknown appearance {scene.appearance!r} (expected one of {', '.join(APPEARANCE_MODELS)})")
    for key in ("gt_mesh", "points"):
        if getattr(scene, key) is not None and not isinstance(getattr(scene, key), str):
            raise InputError(f"{sj}: \"{key}\" must be a file name inside the scene folder")
    n = scene.normalization
    if not (np.all(np.isfinite(n.center)) and np.asarray(n.center).shape == (3,) and np.isfinite(n.scale)
            and 1e-9 < n.scale < 1e9):
        raise InputError(f"{sj}: normalisation must have a finite 3-vector centre and a scale in (1e-9, 1e9), got {n.scale!r}")
    for i, f in enumerate(scene.frames):
        c = f.camera
        where = f"{sj}: frame {i} ({f.file})"
        if c.width <= 0 or c.height <= 0:
            raise InputError(f"{where}: image size must be positive")
        if not (c.fx > 0 and c.fy > 0 and np.isfinite([c.fx, c.fy, c.cx, c.cy]).all()):
            raise InputError(f"{where}: focal lengths must be positive and finite and the principal point finite")
        check_intrinsics(c.width, c.height, c.fx, c.fy, c.cx, c.cy, where)
        if c.c2w.shape != (4, 4) or not np.all(np.isfinite(c.c2w)):
            raise InputError(f"{where}: c2w must be a finite 4x4 matrix")
        if np.abs(c.c2w[:3, 3]).max() > MAX_WORLD or not np.all(np.abs(n.to_normalized(c.c2w[:3, 3])) < MAX_NORMALIZED):
            raise InputError(f"{where}: camera position {c.c2w[:3, 3].tolist()} is implausibly far out (|x| <= "
                             f"{MAX_WORLD:g} in world units and < {MAX_NORMALIZED:g} normalised expected)")
        R = c.c2w[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise InputError(f"{where}: the rotation of c2w is not orthonormal")
        for rel, what in ((f.mask, "mask"), (f.depth, "depth")):
            if rel is not None and not isinstance(rel, str):
                raise InputError(f"{where}: \"{what}\" must be a file name inside the scene folder")
        if f.split not in ("train", "test"):
            raise InputError(f"{where}: split must be 'train' or 'test', got {f.split!r}")
        if check_files:
            from .images import image_size

            p = scene.root / f.file
            if not p.is_file():
                raise InputError(f"{p}: image file is missing")
            wh = image_size(p)
            if wh != (c.width, c.height):
                raise InputError(f"{p}: image is {wh[0]}x{wh[1]} but scene.json says {c.width}x{c.height}")
            from .images import depth_size

            for rel, what, size_of in ((f.mask, "mask", image_size), (f.depth, "depth map", depth_size)):
                if rel is None:
                    continue
                ap = scene.root / rel
                if not ap.is_file():
                    raise InputError(f"{ap}: {what} file is missing")
                if size_of(ap) != (c.width, c.height):
                    raise InputError(f"{ap}: {what} size does not match its image {c.width}x{c.height}")
    if not scene.split_indices("train"):
        raise InputError(f"{sj}: no training images (every frame is split 'test')")
    if check_files and scene.points is not None and not (scene.root / scene.points).is_file():
        raise InputError(f"{scene.root / scene.points}: points file is missing")
    if check_files and scene.gt_mesh is not None and not (scene.root / scene.gt_mesh).is_file():
        raise InputError(f"{scene.root / scene.gt_mesh}: gt_mesh file is missing")
