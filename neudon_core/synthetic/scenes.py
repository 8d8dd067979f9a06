"""Built-in synthetic scenes with known cameras and a ground-truth mesh (the demo's and e2e tests' data).

`generate_scene(out_dir, kind="object" | "room")` writes a normal scene folder (scene.json, images/,
masks/ for objects, gt_mesh.ply in world units) and needs nothing outside the project.

Why it is built the way it is:
- The world frame is deliberately not the normalised frame (world = normalised / scale + center with a
  non-trivial scale and offset), so a missing or doubled (un)normalisation shows up in any metric.
- Images are a deterministic function of the stored GT mesh and the stored camera: the colour depends
  only on the world position and normal of the hit (procedural albedo in the generator's fixed frame,
  Lambertian light fixed in the world), and anti-aliasing uses a fixed sub-pixel grid. The generator
  renders from the mesh as read back from gt_mesh.ply, so `render_views(scene)` reproduces every image.
- Each scene has textured parts and deliberately textureless parts (constant albedo): the object's
  torus and its concave dent; the room's walls, ceiling and cabinet.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..atomic import write_with
from ..errors import ConfigError, InputError
from ..scene.model import SCENE_FILE, Camera, Frame, Normalization, Scene
from .geometry import (
    TEXTURELESS_OBJECT_PARTS,
    TEXTURELESS_ROOM_PARTS,
    object_mesh,
    room_air_sdf,
    room_mesh,
)
from .render import CLEAN, REALISM, MeshRenderer, Realism, ShaderSpec, photo_effects

GT_MESH = "gt_mesh.ply"
GENERATOR = "neudon-synthetic"
GENERATOR_VERSION = 2

# world = normalised / scale + center (object: ~2.2 world units across; room: ~6.3 x 5 x 3.3 "metres")
OBJECT_FRAME = Normalization(center=np.array([0.3, -0.2, 1.5]), scale=0.4)
ROOM_FRAME = Normalization(center=np.array([2.1, 1.4, 1.35]), scale=0.3)


@dataclass(frozen=True)
class SceneDefaults:
    n_views: int
    width: int
    height: int
    fov_deg: float  # field of view across the shorter image side
    frame: Normalization
    background: tuple[float, float, float]
    spp: int  # sub-pixel grid per axis (anti-aliasing)


DEFAULTS = {
    # 56 train + 8 test views; the object fills most of the frame with a >= 5 % margin
    "object": SceneDefaults(64, 160, 160, 44.0, OBJECT_FRAME, (1.0, 1.0, 1.0), 3),
    "room": SceneDefaults(96, 192, 144, 58.0, ROOM_FRAME, (0.0, 0.0, 0.0), 2),
}
_KIND_ALIASES = {"object": "object", "room": "room", "indoor": "room"}
OBJECT_CAMERA_RADIUS = 2.7  # normalised units
OBJECT_CAMERA_Z = (-0.9, 0.93)  # range of the viewing directions' z (unit sphere)


def _canonical_kind(kind: str) -> str:
    if kind not in _KIND_ALIASES:
        raise ConfigError(f"synthetic scene kind must be 'object' or 'room', got {kind!r}")
    return _KIND_ALIASES[kind]


# ---- cameras ----------------------------------------------------------------------------------------


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """c2w (OpenCV axes: x right, y down, z forward) for a camera at `eye` looking at `target`."""
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.asarray(up, dtype=np.float64))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, fwd, eye
    return c2w


def _intrinsics(width: int, height: int, fov_deg: float) -> dict[str, float]:
    f = 0.5 * min(width, height) / np.tan(0.5 * np.deg2rad(fov_deg))  # any aspect keeps the object in view
    return {"width": width, "height": height, "fx": f, "fy": f, "cx": width / 2.0, "cy": height / 2.0}


def object_cameras_normalized(n: int, width: int, height: int, fov_deg: float, seed: int) -> list[Camera]:
    """Fibonacci spiral over the sphere of directions (poles left out), small seeded jitter.

    Why the whole sphere: the object floats (no ground), so every part of the GT surface, the pedestal's
    underside included, is seen by some camera and the geometric metrics measure reconstruction, not
    guesses about surface no view constrains (an upper-hemisphere rig left 17 % of the surface unseen).
    """
    rng = np.random.default_rng(seed)
    i = np.arange(n)
    z = OBJECT_CAMERA_Z[0] + (OBJECT_CAMERA_Z[1] - OBJECT_CAMERA_Z[0]) * (i + 0.5) / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(0, 2 * np.pi)
    dirs = np.stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z], axis=1)
    radius = OBJECT_CAMERA_RADIUS * (1.0 + rng.uniform(-0.04, 0.04, n))
    targets = rng.normal(0.0, 0.02, (n, 3))
    K = _intrinsics(width, height, fov_deg)
    return [Camera(c2w=look_at(dirs[k] * radius[k], targets[k]), **K) for k in range(n)]


def room_cameras_normalized(n: int, width: int, height: int, fov_deg: float, seed: int) -> list[Camera]:
    """Cameras inside the room's free space, looking all around (walls, floor, ceiling, objects)."""
    rng = np.random.default_rng(seed)
    eyes: list[np.ndarray] = []
    while len(eyes) < n:
        cand = rng.uniform([-0.6, -0.45, -0.22], [0.6, 0.45, 0.22], (4 * n, 3))
        cand = cand[room_air_sdf(cand) > 0.2]
        eyes.extend(cand[: n - len(eyes)])
    i = np.arange(n)
    z = -0.75 + (0.6 + 0.75) * (i + 0.5) / n
    phi = i * np.pi * (3.0 - np.sqrt(5.0)) + rng.uniform(0, 2 * np.pi)
    dirs = np.stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z], axis=1)
    K = _intrinsics(width, height, fov_deg)
    return [Camera(c2w=look_at(eyes[k], eyes[k] + dirs[k]), **K) for k in range(n)]


def _to_world(cam: Camera, frame: Normalization) -> Camera:
    c2w = cam.c2w.copy()
    c2w[:3, 3] = frame.to_world(c2w[:3, 3])
    return Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, c2w)


# ---- meshes ------------------------------------------------------------------------------------------


def gt_mesh_world(kind: str, mesh_resolution: int = 192):
    """The ground-truth mesh of a synthetic scene kind in world units (before the PLY round trip)."""
    kind = _canonical_kind(kind)
    mesh = object_mesh(mesh_resolution) if kind == "object" else room_mesh()
    mesh.vertices = DEFAULTS[kind].frame.to_world(mesh.vertices)
    return mesh


def load_gt_mesh(path: str | Path):
    """Read a GT mesh exactly as stored (no merging or reordering) as a trimesh.Trimesh."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: GT mesh file is missing")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types on bad files
        raise InputError(f"{path}: unreadable mesh ({type(e).__name__}: {e})") from None
    if len(mesh.faces) == 0:
        raise InputError(f"{path}: mesh has no faces")
    return mesh


# ---- rendering ---------------------------------------------------------------------------------------


def _spec_from_scene(scene: Scene) -> tuple[ShaderSpec, int]:
    info = scene.source.get("synthetic")
    if not isinstance(info, dict) or scene.gt_mesh is None:
        raise InputError(f"{scene.path}: not a synthetic scene (no source.synthetic / gt_mesh)")
    kind = _canonical_kind(info["kind"])
    spec = ShaderSpec(kind=kind, frame=DEFAULTS[kind].frame, background=tuple(info["background"]))
    return spec, int(info["spp"])


def _realism_of(scene: Scene) -> Realism:
    r = scene.source.get("synthetic", {}).get("realism") or {}
    return Realism(**r) if isinstance(r, dict) else CLEAN


def resolve_realism(realism: Realism | str | None) -> Realism:
    if realism is None:
        return CLEAN
    if isinstance(realism, Realism):
        return realism
    if realism not in REALISM:
        raise ConfigError(f"unknown realism {realism!r} (expected one of {', '.join(REALISM)})")
    return REALISM[realism]


def render_views(
    mesh_or_scene,
    cameras: Sequence[Camera | Frame] | None = None,
    *,
    kind: str = "object",
    spp: int | None = None,
    background: tuple[float, float, float] | None = None,
    with_alpha: bool = False,
) -> list[np.ndarray]:
    """Render a world-frame mesh (trimesh, or a Scene's gt_mesh) from cameras with the synthetic shader.

    Returns float64 HxWx3 RGB in [0, 1] per camera (HxWx4 with the hit coverage as alpha when
    `with_alpha`). Given a Scene, its stored kind / spp / background are used and `cameras` defaults to
    all its frames. The shader's albedo frame is the kind's fixed world frame, not the scene's stored
    normalisation, so the images depend on world positions only. A realistic scene's highlights are
    reproduced; its per-image noise, exposure and white balance are not.
    """
    realism = CLEAN
    if isinstance(mesh_or_scene, Scene):
        scene = mesh_or_scene
        spec, spp = _spec_from_scene(scene)
        realism = _realism_of(scene)
        mesh = load_gt_mesh(scene.gt_mesh_path())
        cameras = [f.camera for f in scene.frames] if cameras is None else cameras
    else:
        mesh = load_gt_mesh(mesh_or_scene) if isinstance(mesh_or_scene, (str, Path)) else mesh_or_scene
        k = _canonical_kind(kind)
        bg = DEFAULTS[k].background if background is None else background
        spec = ShaderSpec(kind=k, frame=DEFAULTS[k].frame, background=tuple(bg))
        spp = DEFAULTS[k].spp if spp is None else spp
        if cameras is None:
            raise ConfigError("render_views: cameras are required when rendering a mesh")
    renderer = MeshRenderer(mesh.vertices, mesh.faces, spec, spp=spp, realism=realism)
    out = []
    for c in cameras:
        cam = c.camera if isinstance(c, Frame) else c
        r = renderer.render(cam)
        out.append(np.concatenate([r.rgb, r.alpha[..., None]], axis=2) if with_alpha else r.rgb)
    return out


# ---- the generator -----------------------------------------------------------------------------------


def _prepare_out_dir(out: Path) -> None:
    """Refuse to write into a folder with other content; clear the files of an older synthetic scene."""
    if not out.exists():
        out.mkdir(parents=True)
        return
    if not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not any(out.iterdir()):
        return
    try:
        old = Scene.load(out, check_files=False)
    except InputError:
        old = None
    if old is None or old.source.get("reader") != GENERATOR:
        raise InputError(f"{out}: folder is not empty and is not a synthetic scene; choose an empty folder")
    for sub in ("images", "masks", "depth"):
        if (out / sub).is_dir():
            shutil.rmtree(out / sub)


def generate_scene(
    out_dir: str | Path,
    kind: str = "object",
    n_views: int | None = None,
    width: int | None = None,
    height: int | None = None,
    seed: int = 0,
    test_every: int = 8,
    *,
    spp: int | None = None,
    mesh_resolution: int = 192,
    progress: bool = True,
    masks: bool = True,
    realism: Realism | str | None = None,
) -> Scene:
    """Write a synthetic scene folder and return it loaded (kind "object" or "room"; "indoor" = "room").

    Defaults per kind are in `DEFAULTS` (object: 64 views 160x160; room: 96 views 192x144). Every
    `test_every`-th view (0, 8, 16, ...) is split "test". `spp` is the sub-pixel grid per axis (default per kind).
    `masks=False` leaves the object's masks out, as most phone and SfM captures come (the background colour
    is still in the images). `realism` ("clean", the default, "realistic" or a Realism): sensor noise,
    per-image exposure and white balance and a specular highlight, drawn per image from `seed`.
    """
    from ..progress import make_progress
    from ..scene.images import write_depth, write_image

    kind = _canonical_kind(kind)
    d = DEFAULTS[kind]
    n_views = d.n_views if n_views is None else int(n_views)
    width = d.width if width is None else int(width)
    height = d.height if height is None else int(height)
    if n_views < 2 or width < 8 or height < 8:
        raise ConfigError("synthetic scene needs at least 2 views of at least 8x8 pixels")
    if test_every < 2:
        raise ConfigError("test_every must be at least 2 (some views must stay for training)")
    spp = d.spp if spp is None else int(spp)
    if spp < 1:
        raise ConfigError("spp must be at least 1")
    out = Path(out_dir)
    _prepare_out_dir(out)

    # the GT mesh goes through its file, so the images come from exactly what is stored
    mesh = gt_mesh_world(kind, mesh_resolution)
    write_with(out / GT_MESH, lambda tmp: mesh.export(tmp, file_type="ply"))
    mesh = load_gt_mesh(out / GT_MESH)

    fov = d.fov_deg  # across the shorter side, whatever the image size
    make = object_cameras_normalized if kind == "object" else room_cameras_normalized
    cameras = [_to_world(c, d.frame) for c in make(n_views, width, height, fov, seed)]
    spec = ShaderSpec(kind=kind, frame=d.frame, background=d.background)
    real = resolve_realism(realism)
    renderer = MeshRenderer(mesh.vertices, mesh.faces, spec, spp=spp, realism=real)

    frames: list[Frame] = []
    missed = 0
    with make_progress(transient=True) as bar:
        task = bar.add_task(f"synthetic {kind}", total=n_views, status="", visible=progress)
        for i, cam in enumerate(cameras):
            r = renderer.render(cam)
            name = f"{i:03d}.png"
            write_image(out / "images" / name, photo_effects(r.rgb, real, np.random.default_rng([seed, i, 7])))
            mask = None
            if kind == "object" and masks:
                mask = f"masks/{name}"
                write_image(out / mask, r.alpha)
            else:
                missed += int(np.count_nonzero(r.alpha < 1.0))  # a closed room: should stay 0
            split = "test" if i % test_every == 0 else "train"
            dep = f"depth/{i:03d}.npy"  # exact z-depth, for the depth-prior presets (monosdf); RGB-only fits ignore it
            write_depth(out / dep, renderer.depth(cam))
            frames.append(Frame(file=f"images/{name}", camera=cam, mask=mask, split=split, depth=dep))
            bar.update(task, advance=1, status=f"{i + 1}/{n_views} views")

    scene = Scene(
        root=out,
        frames=frames,
        kind="object" if kind == "object" else "indoor",
        normalization=Normalization(center=d.frame.center.copy(), scale=d.frame.scale),
        gt_mesh=GT_MESH,
        source={
            "reader": GENERATOR,
            "synthetic": {
                "kind": kind,
                "version": GENERATOR_VERSION,
                "seed": int(seed),
                "spp": int(spp),
                "mesh_resolution": int(mesh_resolution),
                "background": list(map(float, d.background)),
                "fov_deg": float(fov),
                "masks": bool(masks and kind == "object"),
                "realism": {k: float(v) for k, v in real.__dict__.items()},
                "pixels_missing_the_mesh": missed if kind == "room" else None,
                "textureless_parts": list(TEXTURELESS_OBJECT_PARTS if kind == "object" else TEXTURELESS_ROOM_PARTS),
            },
        },
    )
    scene.save()
    return Scene.load(out / SCENE_FILE)
