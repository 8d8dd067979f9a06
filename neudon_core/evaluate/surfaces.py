"""Surfaces to evaluate: a triangle mesh or a point cloud, loaded once, checked, and sampled reproducibly.

Why a small type of our own: metrics, protocols and the sparsification analysis all need the same three
things (points, optional faces, optional per-vertex properties such as `sdf_variance`), and every loader
error must name the file and the problem instead of surfacing as an open3d / trimesh traceback.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..progress import console

DEFAULT_N_POINTS = 200_000  # per side; enough for 3-digit F1 on an object (see `neudon bench eval`)
MAX_SAMPLE_POINTS = 50_000_000  # 1.2 GB of float64 points per side: more is a typo in --density


@dataclass
class Surface:
    """Vertices (N,3) float64, faces (M,3) int64 or None for a point cloud, per-vertex properties."""

    vertices: np.ndarray
    faces: np.ndarray | None = None
    vertex_props: dict[str, np.ndarray] = field(default_factory=dict)
    path: Path | None = None

    @property
    def is_mesh(self) -> bool:
        return self.faces is not None and len(self.faces) > 0

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<surface>"

    def face_areas(self) -> np.ndarray:
        if not self.is_mesh:
            return np.zeros(0)
        tri = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)

    def area(self) -> float:
        return float(self.face_areas().sum())

    def bbox_diagonal(self) -> float:
        if len(self.vertices) == 0:
            return 0.0
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))

    def transformed(self, fn) -> "Surface":
        """A copy with `fn` applied to the vertices (e.g. `Normalization.to_normalized`, a 4x4 similarity)."""
        return Surface(np.asarray(fn(self.vertices), dtype=np.float64), self.faces, dict(self.vertex_props), self.path)


def apply_transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 (similarity) transform to (N,3) points."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def load_surface(path: str | Path, role: str = "mesh") -> Surface:
    """Load a PLY / OBJ / OFF / STL / XYZ file as a mesh or point cloud, keeping PLY vertex properties.

    `role` ("mesh", "ground truth", ...) only words the error messages.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {role} file is missing")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: {role} file is empty")
    try:
        # process=False keeps vertex order and count, so per-vertex properties stay aligned.
        obj = trimesh.load(str(path), process=False, force=None)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise InputError(f"{path}: cannot read {role} ({type(e).__name__}: {e})") from None
    if isinstance(obj, trimesh.Scene):
        geoms = [g for g in obj.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise InputError(f"{path}: {role} holds no triangle mesh")
        obj = trimesh.util.concatenate(geoms)
    props: dict[str, np.ndarray] = {}
    raw = getattr(obj, "metadata", {}).get("_ply_raw") if hasattr(obj, "metadata") else None
    if raw and "vertex" in raw:
        data = raw["vertex"].get("data")
        if isinstance(data, dict):  # trimesh's ASCII PLY reader: one array per property
            cols = {n: np.asarray(v) for n, v in data.items()}
        elif data is not None and data.dtype.names:
            cols = {n: np.asarray(data[n]) for n in data.dtype.names}
        else:
            cols = {}
        for n, col in cols.items():
            if n not in ("x", "y", "z") and col.ndim == 1:
                props[n] = col
    if isinstance(obj, trimesh.Trimesh):
        surf = Surface(np.asarray(obj.vertices, dtype=np.float64), np.asarray(obj.faces, dtype=np.int64), props, path)
    elif isinstance(obj, trimesh.PointCloud):
        surf = Surface(np.asarray(obj.vertices, dtype=np.float64), None, props, path)
    else:
        raise InputError(f"{path}: {role} is neither a mesh nor a point cloud ({type(obj).__name__})")
    return surf


def check_surface(surf: Surface, role: str = "mesh", allow_non_manifold: bool = False) -> Surface:
    """Reject what would make metrics meaningless; one message naming the file and the problem.

    Non-manifold edges (shared by more than two faces) are an error for a predicted mesh unless allowed
    (marching cubes never makes them, so they mean a broken export), and a warning for ground truth
    (laser-scan meshes often have a few).
    """
    where = surf.name
    if len(surf.vertices) == 0:
        raise InputError(f"{where}: {role} is empty (no vertices)")
    if not np.all(np.isfinite(surf.vertices)):
        bad = int((~np.isfinite(surf.vertices).all(1)).sum())
        raise InputError(f"{where}: {role} has {bad} vertices with NaN or infinite coordinates")
    if surf.faces is not None and len(surf.faces) == 0 and role != "ground truth":
        # A PLY that declares faces but has none is a mesh export that went wrong.
        raise InputError(f"{where}: {role} is empty (no faces)")
    if surf.is_mesh:
        f = surf.faces
        if f.min() < 0 or f.max() >= len(surf.vertices):
            raise InputError(f"{where}: {role} has faces that index missing vertices")
        if surf.area() <= 0:
            raise InputError(f"{where}: {role} has zero surface area (all faces degenerate)")
        n_nm = count_non_manifold_edges(f)
        if n_nm:
            msg = f"{where}: {role} is non-manifold ({n_nm} edges shared by more than two faces)"
            if allow_non_manifold or role == "ground truth":
                console.print(f"[yellow]warning:[/] {msg}", highlight=False, soft_wrap=True)
            else:
                raise InputError(msg + "; pass --allow-non-manifold to evaluate it anyway")
    return surf


def count_non_manifold_edges(faces: np.ndarray) -> int:
    """Undirected edges used by more than two faces."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts > 2).sum())


def sample_points(surf: Surface, n_points: int | None = None, density: float | None = None, seed: int = 0) -> np.ndarray:
    """Points uniformly by area on a mesh (fixed seed), or the points of a point cloud.

    `density` (points per unit area) overrides `n_points`; a point cloud is subsampled to `n_points` with
    the same seed when it has more, and returned whole otherwise.
    """
    rng = np.random.default_rng(seed)
    if not surf.is_mesh:
        pts = surf.vertices
        if n_points is not None and len(pts) > n_points:
            pts = pts[np.sort(rng.choice(len(pts), n_points, replace=False))]
        return pts
    total = surf.area()
    if density is not None:
        if density <= 0:
            raise InputError(f"{surf.name}: sampling density must be > 0, got {density}")
        n_f = float(np.ceil(total * density))
        if not n_f <= MAX_SAMPLE_POINTS:
            raise InputError(f"{surf.name}: density {density:g} would sample {n_f:.3g} points on its area "
                             f"{total:.4g} (at most {MAX_SAMPLE_POINTS:,}); lower --density")
        n = int(n_f)
    else:
        n = int(n_points if n_points is not None else DEFAULT_N_POINTS)
    if n <= 0:
        raise InputError(f"{surf.name}: number of sample points must be > 0, got {n}")
    import trimesh

    mesh = trimesh.Trimesh(surf.vertices, surf.faces, process=False, validate=False)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)
