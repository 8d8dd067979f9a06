"""Which parts of a mesh any camera of the capture can see: hidden shells are dropped by `neudon mesh`.

Why: a free scale early in training (the paper's bound starts at infinity) lets the SDF close small shells
inside the solid. No photo constrains them, no user wants them, and they count as geometry error (the demo
object: 3 % of the faces, 0.3-0.4 units inside the surface). A shell is dropped only as a whole connected
component that no ray from any camera of the scene hits, so nothing a photo shows is ever removed.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from ..raycast import camera_grid_rays, raycasting_scene
from .components import component_labels

RAY_SIDE = 192  # rays per camera along its longer image side (a visibility test, not a rendering)
MIN_HITS = 2  # a component hit by fewer rays than this, over all cameras, counts as hidden


def face_hits(vertices: np.ndarray, faces: np.ndarray, cameras: Iterable, side: int = RAY_SIDE) -> np.ndarray:
    """(F,) how many pixel-grid rays of the cameras (`side` rays along each image's longer side) hit each
    face first."""
    import open3d as o3d

    hits = np.zeros(len(faces), dtype=np.int64)
    if len(faces) == 0:
        return hits
    caster = raycasting_scene(vertices, faces)
    for cam in cameras:
        rays, _ = camera_grid_rays(cam, side / max(cam.width, cam.height))
        ids = caster.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy().astype(np.int64)
        hits += np.bincount(ids[ids != caster.INVALID_ID], minlength=len(faces))
    return hits


def hidden_faces(vertices: np.ndarray, faces: np.ndarray, cameras: Iterable, side: int = RAY_SIDE,
                 min_hits: int = MIN_HITS) -> np.ndarray:
    """(F,) bool: faces of connected components that no camera sees (fewer than `min_hits` rays in all)."""
    cameras = list(cameras)
    if len(faces) == 0 or not cameras:  # no cameras: nothing is known to be hidden
        return np.zeros(len(faces), dtype=bool)
    hits = face_hits(vertices, faces, cameras, side)
    n, labels = component_labels(len(vertices), faces)
    face_lab = labels[faces[:, 0]]
    comp_hits = np.bincount(face_lab, weights=hits, minlength=n)
    return comp_hits[face_lab] < min_hits
