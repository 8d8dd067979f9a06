"""`neudon mesh` drops whole components no camera sees, and nothing a camera sees."""

from __future__ import annotations

import numpy as np
import trimesh

from neudon_core.mesh.visibility import hidden_faces
from neudon_core.scene.model import Camera


def look_at(eye: np.ndarray, target=np.zeros(3)) -> np.ndarray:
    """OpenCV camera-to-world looking from eye at target (y down)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(z, -up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, y, z], 1)
    m[:3, 3] = eye
    return m


def ring_cameras(n: int = 8, radius: float = 3.0) -> list[Camera]:
    cams = []
    for a in np.linspace(0, 2 * np.pi, n, endpoint=False):
        eye = np.array([radius * np.cos(a), radius * np.sin(a), 0.8])
        cams.append(Camera(width=64, height=48, fx=60.0, fy=60.0, cx=32.0, cy=24.0, c2w=look_at(eye)))
    return cams


def scene_parts(open_outer: bool = False):
    outer = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    if open_outer:  # cut a window facing the first camera (+x side)
        keep = outer.triangles_center[:, 0] < 0.45
        outer = trimesh.Trimesh(outer.vertices, outer.faces[keep], process=False)
    inner = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    side = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    side.apply_translation([0.0, 0.95, 0.0])
    parts = [outer, inner, side]
    mesh = trimesh.util.concatenate(parts)
    owner = np.concatenate([np.full(len(p.faces), i) for i, p in enumerate(parts)])
    return mesh, owner


def test_an_enclosed_shell_is_hidden_and_visible_parts_are_not():
    mesh, owner = scene_parts()
    hidden = hidden_faces(np.asarray(mesh.vertices), np.asarray(mesh.faces), ring_cameras())
    assert hidden[owner == 1].all()  # the shell inside the sphere
    assert not hidden[owner == 0].any() and not hidden[owner == 2].any()


def test_a_shell_seen_through_a_hole_is_kept():
    mesh, owner = scene_parts(open_outer=True)
    hidden = hidden_faces(np.asarray(mesh.vertices), np.asarray(mesh.faces), ring_cameras())
    assert not hidden.any()


def test_without_cameras_nothing_is_hidden():
    mesh, _ = scene_parts()
    assert not hidden_faces(np.asarray(mesh.vertices), np.asarray(mesh.faces), []).any()
