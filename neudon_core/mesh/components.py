"""Connected components of the merged mesh (so `--keep-largest` sees the whole mesh, not one block)."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def component_labels(n_vertices: int, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Vertex labels of the face-connectivity graph."""
    f = np.asarray(faces, dtype=np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    g = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    return connected_components(g, directed=False)


def largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the component with the most faces; vertices are re-indexed compactly."""
    if len(faces) == 0:
        return vertices, faces
    n, labels = component_labels(len(vertices), faces)
    if n <= 1:
        return vertices, faces
    face_lab = labels[faces[:, 0]]
    best = int(np.argmax(np.bincount(face_lab, minlength=n)))
    return keep_faces(vertices, faces, face_lab == best)


def inside_unit_sphere(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the faces whose centroid is inside the unit sphere (normalised frame).

    Why: object and outdoor scenes sample rays inside the unit sphere only, so the SDF in the corners of
    the [-1, 1]^3 box is never supervised and its zero level there is an extrapolation (on `fox`, 28 % of
    the faces were such sheets)."""
    if len(faces) == 0:
        return vertices, faces
    c = vertices[faces].mean(1)
    return keep_faces(vertices, faces, (c * c).sum(1) <= 1.0)


def compact(n_vertices: int, faces: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(used vertices mask, the kept faces re-indexed onto them): per-vertex arrays follow with [used]."""
    faces = faces[keep]
    used = np.zeros(n_vertices, dtype=bool)
    used[faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return used, remap[faces].astype(faces.dtype)


def keep_faces(vertices: np.ndarray, faces: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The faces where `keep`, with their vertices re-indexed compactly."""
    used, faces = compact(len(vertices), faces, keep)
    return vertices[used], faces
