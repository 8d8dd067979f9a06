"""DTU / NeuS / IDR layout: `cameras_sphere.npz` (world_mat_i = K[R|t], scale_mat_i) + `image/` + `mask/`.

Pixel centres there are at integer coordinates (as NeuS builds its rays), so cx, cy shift by +0.5 here.
The i-th camera belongs to the i-th image in sorted order (as in NeuS / IDR). `scale_mat` maps the unit
sphere to the object in world units, so it *is* the normalisation: centre = its translation, scale = 1/s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import InputError
from ..images import read_mask
from ..model import Camera, Frame, Normalization, Scene
from .common import (
    ReaderOptions,
    check_images,
    copy_file,
    finish_scene,
    list_images,
    require_count,
    require_dir,
    run_tasks,
    scene_image_name,
    scene_mask_name,
    write_mask,
)

MAX_SKEW = 1e-3  # |skew| / fx above this cannot be represented by a pinhole without skew


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3x4 projection K[R|t] (any scale) -> (K with positive diagonal and K[2,2]=1, 4x4 c2w in OpenCV axes)."""
    from scipy.linalg import rq

    P = np.asarray(P, dtype=np.float64)[:3, :4]
    M = P[:, :3]
    if np.linalg.det(M) < 0:  # P and -P project alike; pick the sign that makes R a rotation
        P = -P
        M = P[:, :3]
    K, R = rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K, R = K @ D, D @ R
    K = K / K[2, 2]
    C = -np.linalg.solve(M, P[:, 3])
    c2w = np.eye(4)
    c2w[:3, :3] = R.T
    c2w[:3, 3] = C
    return K, c2w


def _matrix(value, npz: Path, key: str) -> np.ndarray:
    """A finite 3x4 or 4x4 float matrix from the npz, or one line naming the key."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{npz}: {key} is not numeric") from None
    if m.shape not in ((3, 4), (4, 4)):
        raise InputError(f"{npz}: {key} must be 3x4 or 4x4, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise InputError(f"{npz}: {key} has NaN or infinite entries")
    return m


def read_dtu(path: Path, out: Path, opts: ReaderOptions | None = None) -> Scene:
    """A DTU/NeuS scan folder -> scene folder (kind "object", normalisation from scale_mat)."""
    opts = opts or ReaderOptions()
    path = require_dir(Path(path), "DTU scan folder")
    npz = path / "cameras_sphere.npz"
    if not npz.is_file():
        npz = path / "cameras.npz"
    if not npz.is_file():
        raise InputError(f"{path / 'cameras_sphere.npz'}: camera file does not exist")
    try:
        cams = dict(np.load(npz))
    except Exception as e:
        raise InputError(f"{npz}: unreadable camera file ({type(e).__name__})") from None
    img_dir = path / "image" if (path / "image").is_dir() else path / "images"
    images = list_images(img_dir)
    require_count(len(images), img_dir)
    masks = list_images(path / "mask") if (path / "mask").is_dir() else None
    if masks is not None and len(masks) != len(images):
        raise InputError(f"{path / 'mask'}: {len(masks)} masks for {len(images)} images")
    for i in range(len(images)):
        if f"world_mat_{i}" not in cams:
            raise InputError(f"{npz}: no world_mat_{i} for image {images[i].name}")
        cams[f"world_mat_{i}"] = _matrix(cams[f"world_mat_{i}"], npz, f"world_mat_{i}")
        if abs(np.linalg.det(cams[f"world_mat_{i}"][:3, :3])) < 1e-12:
            raise InputError(f"{npz}: world_mat_{i} is singular (not a projection)")
    S = _matrix(cams.get("scale_mat_0", np.eye(4)), npz, "scale_mat_0")
    if not (abs(S[0, 0] - S[1, 1]) < 1e-9 * abs(S[0, 0]) and abs(S[0, 0] - S[2, 2]) < 1e-9 * abs(S[0, 0]) and S[0, 0] > 0):
        raise InputError(f"{npz}: scale_mat_0 is not a uniform scale + translation")
    norm = Normalization(center=S[:3, 3].copy(), scale=float(1.0 / S[0, 0]))
    sizes = check_images(images)

    def one(i: int) -> Frame:
        K, c2w = decompose_projection(cams[f"world_mat_{i}"])
        w, h = sizes[i]
        if abs(K[0, 1]) > MAX_SKEW * K[0, 0]:
            raise InputError(f"{npz}: world_mat_{i} has a skewed K (skew {K[0, 1]:.3g}), not supported")
        rel = scene_image_name(images[i].name)
        copy_file(images[i], out / rel)
        mrel = None
        if masks is not None:
            m = read_mask(masks[i])
            if m.shape != (h, w):
                raise InputError(f"{masks[i]}: mask is {m.shape[1]}x{m.shape[0]}, its image {w}x{h}")
            mrel = scene_mask_name(images[i].name)
            write_mask(out / mrel, m)
        # NeuS / IDR put pixel centres at integer coordinates; ours are at +0.5 (as COLMAP's).
        cam = Camera(width=w, height=h, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5, c2w=c2w)
        return Frame(file=rel, camera=cam, mask=mrel)

    out = Path(out)
    frames = run_tasks(one, list(range(len(images))), "copying images")
    for i, f in enumerate(frames):
        _, z = f.camera.project(norm.center[None])
        if z[0] <= 0:
            raise InputError(f"{npz}: world_mat_{i} puts the scene centre behind the camera")
    src = {"reader": "dtu", "path": str(path.resolve()), "cameras": npz.name,
           "region_of_interest": f"the unit sphere of {npz.name}'s scale_mat_0 (radius {1.0 / norm.scale:.4g} world "
                                 "units), as NeuS and IDR"}
    # One fixed lighting for every image of a scan (the lab's lights, one setting): per-image appearance codes
    # have nothing to model, and held-out views render with their mean (examples/benchmarks.md, 2026-12-21).
    return finish_scene(out, frames, opts.scene_kind("object"), opts, normalization=norm, source=src,
                        appearance="none")
