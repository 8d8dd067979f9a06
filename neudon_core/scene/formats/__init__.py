"""Formats: each reader turns one existing dataset format into a complete scene folder (images/, masks/,
scene.json); the writers beside them export a scene (COLMAP, transforms.json, T&T logs) or stage a new one.

`READERS` maps the `neudon prepare --from KIND` names to functions `(path, out, opts) -> Scene`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from ...errors import ConfigError
from ..model import Scene
from .colmap import export_colmap, read_colmap, scene_to_reconstruction
from .output import staged_scene
from .common import ReaderOptions
from .dtu import read_dtu
from .scannetpp import read_scannetpp
from .tnt import read_tnt
from .transforms import export_transforms, read_transforms

Reader = Callable[[Path, Path, ReaderOptions], Scene]

READERS: dict[str, Reader] = {
    "colmap": read_colmap,
    "transforms": read_transforms,  # instant-ngp / nerfstudio
    "nerfstudio": read_transforms,
    "instant-ngp": read_transforms,
    "blender": read_transforms,  # NeRF-synthetic (camera_angle_x, RGBA)
    "dtu": read_dtu,  # also NeuS / IDR cameras_sphere.npz
    "neus": read_dtu,
    "scannetpp": read_scannetpp,
    "tnt": read_tnt,
}


def read_scene(fmt: str, path: Path, out: Path, opts: ReaderOptions | None = None, force: bool = False) -> Scene:
    """Convert `path` (in format `fmt`) into a scene folder at `out` (built aside, swapped in when valid;
    an existing scene at `out` is replaced only with `force`, anything else there is never touched)."""
    try:
        reader = READERS[fmt.lower()]
    except KeyError:
        raise ConfigError(f"unknown input format {fmt!r} (expected one of {', '.join(READERS)})") from None
    opts = opts or ReaderOptions()
    opts.scene_kind("object")  # an unknown --kind fails before any file is written
    if opts.background not in ("white", "black"):
        raise ConfigError(f"unknown background {opts.background!r} (expected white or black)")
    with staged_scene(Path(out), [Path(path), opts.images], force) as stage:
        reader(Path(path), stage, opts)
    return Scene.load(out)


__all__ = [
    "READERS", "ReaderOptions", "read_scene", "read_colmap", "read_transforms", "read_dtu", "read_scannetpp",
    "read_tnt", "export_colmap", "export_transforms", "scene_to_reconstruction",
]
