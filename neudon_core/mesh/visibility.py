"""Which parts of a mesh any camera of the capture can see: hidden shells are dropped by `neudon mesh`.

Why: a free scale early in training (the paper's bound starts at infinity) lets the SDF close small shells
inside the solid. No photo constrains them, no user wants them, and they count as geometry error (the demo
object: 3 % of the faces, 0.3-0.4 units inside the surface). A shell is dropped only as a whole connected
component that no ray from any camera of the scene hits, so nothing a photo shows is ever removed.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from .components import component_labels

RAY_SIDE = 192  # rays per camera along its longer image side (a visibility test, not a rendering)
MIN_HITS = 2  # a component hit by fewer rays than this, over all cameras, counts as hidden


def camera_rays(cameras: Iterable, side: int = RAY_SIDE) -> tuple[np.ndarray, np.ndarray]:
    """(origins, unit directions) of a pixel grid per camera, world frame; cameras as scene.model.Camera."""
    origins, dirs = [], []
    for cam in cameras:
        step = max(cam.width, cam.height) / float(side)
        u = np.arange(step / 2, cam.width, step)
        v = np.arange(step / 2, cam.height, step)
        uu, vv = np.meshgrid(u, v)
        d = np.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, np.ones_like(uu)], -1).reshape(-1, 3)
        d = d @ np.asarray(cam.c2w)[:3, :3].T
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        dirs.append(d)
        origins.append(np.broadcast_to(np.asarray(cam.c2w)[:3, 3], d.shape))
    if not dirs:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.concatenate(origins), np.concatenate(dirs)


def face_hits(vertices: np.ndarray, faces: np.ndarray, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """(F,) how many of the rays hit each face first (open3d's BVH ray caster)."""
    import open3d as o3d

    hits = np.zeros(len(faces), dtype=np.int64)
    if len(faces) == 0 or len(origins) == 0:
        return hits
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)))
    invalid = rc.INVALID_ID
    for a in range(0, len(origins), 2**20):
        rays = np.concatenate([origins[a : a + 2**20], dirs[a : a + 2**20]], 1).astype(np.float32)
        ids = rc.cast_rays(o3d.core.Tensor(rays))["primitive_ids"].numpy().astype(np.int64)
        ids = ids[ids != invalid]
        hits += np.bincount(ids, minlength=len(faces))
    return hits


def hidden_faces(vertices: np.ndarray, faces: np.ndarray, cameras: Iterable, side: int = RAY_SIDE,
                 min_hits: int = MIN_HITS) -> np.ndarray:
    """(F,) bool: faces of connected components that no camera sees (fewer than `min_hits` rays in all)."""
    if len(faces) == 0:
        return np.zeros(0, dtype=bool)
    o, d = camera_rays(cameras, side)
    if len(o) == 0:  # no cameras: nothing is known to be hidden
        return np.zeros(len(faces), dtype=bool)
    hits = face_hits(vertices, faces, o, d)
    n, labels = component_labels(len(vertices), faces)
    face_lab = labels[faces[:, 0]]
    comp_hits = np.bincount(face_lab, weights=hits, minlength=n)
    return comp_hits[face_lab] < min_hits
