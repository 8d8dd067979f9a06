"""Mesh files other tools read (PLY with our attributes; OBJ, GLB, OFF, STL), and decimation.

Why: a res-2048 mesh has ~15M faces, and users take it into Blender, MeshLab or a game engine; nerfstudio and
sdfstudio users ask for OBJ / GLB and smaller meshes. Only PLY keeps the per-vertex SDF variance.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_bytes, write_with
from ..errors import ConfigError
from .ply import write_ply

FORMATS = (".ply", ".obj", ".glb", ".off", ".stl")
MARKED = (".ply", ".obj", ".off")  # text headers that can carry "neudon mesh" (overwrite check)


def write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None,
               variance: np.ndarray | None, comment: str) -> Path:
    """Write by suffix; vertex colours where the format has them (not STL), variance in PLY only."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".ply":
        return write_ply(path, vertices, faces, colors, variance, comment=comment)
    if ext not in FORMATS:
        raise ConfigError(f"{path}: unknown mesh format {ext!r} (one of {', '.join(FORMATS)})")
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64),
                        vertex_colors=None if colors is None else np.asarray(colors, np.uint8), process=False)
    if ext == ".glb":
        return write_with(path, lambda tmp: m.export(str(tmp), file_type="glb"))
    if ext == ".stl":  # binary, no room for a comment
        return write_bytes(path, m.export(file_type="stl"))
    text = m.export(file_type=ext[1:])  # OBJ and OFF are text
    text = text.decode() if isinstance(text, bytes) else text
    if ext == ".obj":
        text = f"# {comment}\n" + text
    else:  # OFF allows comments after its first line
        first, _, rest = text.partition("\n")
        text = f"{first}\n# {comment}\n{rest}"
    return write_bytes(path, text.encode())


def decimate(vertices: np.ndarray, faces: np.ndarray, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation (open3d) to about `target_faces` faces."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, np.float64)),
                                  o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    s = m.simplify_quadric_decimation(int(target_faces))
    s.remove_unreferenced_vertices()
    return np.asarray(s.vertices, np.float64), np.asarray(s.triangles, np.int32)
