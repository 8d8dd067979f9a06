"""ScanNet++ DSLR: the nerfstudio-format transforms of the undistorted images, plus the laser-scan mesh.

Layout (per scene): `dslr/nerfstudio/transforms_undistorted.json`, `dslr/undistorted_images/`,
`dslr/undistorted_anon_masks/` (nonzero = valid, i.e. not anonymised), `scans/mesh_aligned_0.05.ply`.
Frames flagged `is_bad` are skipped; `test_frames` become the test split. The mesh, when present, is the
ground truth and also bounds the room for the indoor normalisation.
"""

from __future__ import annotations

from pathlib import Path

from ...errors import InputError
from ..model import Scene
from .common import ReaderOptions, require_dir
from .transforms import _read_points, read_transforms_files

TRANSFORMS = Path("dslr/nerfstudio/transforms_undistorted.json")
IMAGES = Path("dslr/undistorted_images")
MASKS = Path("dslr/undistorted_anon_masks")
MESH = Path("scans/mesh_aligned_0.05.ply")


def read_scannetpp(path: Path, out: Path, opts: ReaderOptions | None = None) -> Scene:
    """A ScanNet++ scene folder -> scene folder (kind "indoor")."""
    opts = opts or ReaderOptions()
    path = require_dir(Path(path), "ScanNet++ scene folder")
    js = path / TRANSFORMS
    if not js.is_file():
        raise InputError(f"{js}: ScanNet++ transforms file does not exist (is {path} a ScanNet++ scene folder?)")
    images = opts.images or path / IMAGES
    require_dir(images, "image folder")
    masks = path / MASKS if (path / MASKS).is_dir() else images
    mesh = path / MESH if (path / MESH).is_file() else None
    points = _read_points(mesh) if mesh is not None else None
    return read_transforms_files(
        out, opts, [(js, "train")], "scannetpp", default_kind="indoor", image_root=images, mask_root=masks,
        skip_bad=True, test_key="test_frames", points=points, gt_mesh_src=mesh,
        extra_source={"scene_id": path.name},
    )
