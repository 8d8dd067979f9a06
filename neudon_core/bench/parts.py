"""Where a reconstruction's error is: per part of a built-in synthetic scene, and pictures from its cameras.

Why: one F1 hides which surfaces fail. On the built-in room the textured floor and furniture are within a
voxel while the plain walls and ceiling are not; a table by part (share of the GT within the threshold, the
median signed offset along the GT normal) and the error-coloured mesh seen from the scene's own cameras
(inside the room: an orbit view from outside shows the back of the walls) say which, and which way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import runs
from ..atomic import write_json, write_with
from ..errors import InputError


@dataclass
class PartsConfig:
    run: str
    mesh: str | None = None  # default RUN/mesh.ply
    threshold: float = 0.01  # normalised units
    n_points: int = 200_000
    views: int = 3  # scene cameras the error pictures are seen from
    fov_deg: float = 90.0  # wider than the photo's, to see a room's corners
    size: int = 384
    out: str | None = None  # default RUN/parts/


def part_names(kind: str, x: np.ndarray, normals: np.ndarray) -> np.ndarray | None:
    """Part name per GT point of a built-in synthetic scene (normalised frame); the room's shell split into
    floor, walls and ceiling by its normal; None for any other scene."""
    from ..synthetic import geometry as G

    if kind == "object":
        _, part = G.object_albedo(x)
        return np.asarray(G.OBJECT_PARTS)[part]
    if kind == "room":
        _, part = G.room_albedo(x, normals)
        names = np.asarray(G.ROOM_PARTS)[part].astype(object)
        shell = names == "shell"
        nz = normals[:, 2]
        names[shell & (nz > 0.7)] = "floor"
        names[shell & (nz < -0.7)] = "ceiling"
        names[shell & (np.abs(nz) <= 0.7)] = "walls"
        return names.astype(str)
    return None


def closest_points(vertices: np.ndarray, faces: np.ndarray, query: np.ndarray) -> np.ndarray:
    import open3d as o3d

    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)))
    return sc.compute_closest_points(o3d.core.Tensor(np.ascontiguousarray(query, np.float32)))["points"].numpy()


def run_parts(cfg: PartsConfig) -> dict[str, Any]:
    import trimesh

    from ..scene.model import Scene

    run_dir = runs.check_run(cfg.run, need_checkpoint=False)
    info = runs.read_run_info(run_dir)
    scene = Scene.load(info["scene"], check_files=False)
    mesh_path = Path(cfg.mesh) if cfg.mesh else run_dir / runs.MESH
    if not mesh_path.is_file():
        raise InputError(f"{mesh_path}: no mesh (run `neudon mesh {run_dir}` first, or pass --mesh)")
    if scene.gt_mesh_path() is None or not scene.gt_mesh_path().is_file():
        raise InputError(f"{scene.root}: the scene has no gt_mesh to measure against")
    nz = scene.normalization
    gt = trimesh.load(scene.gt_mesh_path(), process=False, force="mesh")
    if len(getattr(gt, "faces", ())) == 0:
        raise InputError(f"{scene.gt_mesh_path()}: the reference has no faces (a point cloud); `bench parts` needs a "
                         "surface ground truth such as the built-in scenes' (use `neudon eval` for point references)")
    pred = trimesh.load(mesh_path, process=False, force="mesh")
    gv, pv = nz.to_normalized(np.asarray(gt.vertices)), nz.to_normalized(np.asarray(pred.vertices))
    gt_n = trimesh.Trimesh(gv, gt.faces, process=False)
    pts, fi = trimesh.sample.sample_surface_even(gt_n, cfg.n_points, seed=0)
    nrm = gt_n.face_normals[fi]
    cl = closest_points(pv, pred.faces, pts)
    d = np.linalg.norm(cl - pts, axis=1)
    signed = ((cl - pts) * nrm).sum(1)  # > 0: the prediction lies on the side the GT normal points to
    synth = (scene.source.get("synthetic") or {}).get("kind") if isinstance(scene.source, dict) else None
    names = part_names(synth, pts, nrm) if synth else None
    t = cfg.threshold
    rows = [{"part": "all", "share": 1.0, "within": float(np.mean(d < t)), "within_2t": float(np.mean(d < 2 * t)),
             "median_abs": float(np.median(d)), "median_signed": float(np.median(signed))}]
    if names is not None:
        for name in dict.fromkeys(names):
            m = names == name
            rows.append({"part": str(name), "share": float(m.mean()), "within": float(np.mean(d[m] < t)),
                         "within_2t": float(np.mean(d[m] < 2 * t)), "median_abs": float(np.median(d[m])),
                         "median_signed": float(np.median(signed[m]))})
    out = Path(cfg.out) if cfg.out else run_dir / "parts"
    # error of every predicted vertex (distance to the GT surface), seen from the scene's cameras
    v_err = np.linalg.norm(closest_points(gv, gt.faces, pv) - pv, axis=1)
    cams = [scene.frames[i].camera for i in (scene.split_indices("test") or scene.split_indices("train"))]
    pick = [cams[int(round(k))] for k in np.linspace(0, len(cams) - 1, min(cfg.views, len(cams)))]
    poses = []
    for c in pick:  # the camera in the normalised frame: same axes, centre moved and scaled
        c2w = np.array(c.c2w, np.float64)
        c2w[:3, 3] = nz.to_normalized(c2w[:3, 3])
        poses.append(c2w)
    pictures = save_views_from_cameras(pv, pred.faces, v_err, 3 * t, poses,
                                       out / "error_from_cameras.png", cfg.fov_deg, cfg.size,
                                       f"{run_dir.name}: distance to GT, capped at {3 * t:g} (normalised)")
    report = {"run": str(run_dir), "mesh": str(mesh_path), "threshold": t, "synthetic": synth, "parts": rows,
              "sign": "median_signed > 0: the prediction lies on the side the GT normal points to "
                      "(in the built-in room: toward the cameras)",
              "picture": str(pictures)}
    write_json(out / "parts.json", report)
    return report


def save_views_from_cameras(vertices, faces, dist, cap, c2ws, path: Path, fov_deg: float, size: int,
                            title: str) -> Path:
    """One PNG: the error-coloured mesh from each camera pose (normalised frame), with a colour bar."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    from ..report.error_views import ERROR_VIEW_CMAP, error_vertex_colors
    from ..report.snapshots import render_vertex_colors

    colors = error_vertex_colors(dist, cap)
    fig, axes = plt.subplots(1, len(c2ws), figsize=(3.3 * len(c2ws) + 0.8, 3.4), dpi=100, squeeze=False)
    for ax, c2w in zip(axes[0], c2ws):
        img = render_vertex_colors(vertices, faces, colors, np.asarray(c2w), size, size, fov_deg)  # both OpenCV axes
        ax.imshow(np.clip(img, 0, 1))
        ax.axis("off")
    sm = ScalarMappable(norm=Normalize(0.0, cap), cmap=ERROR_VIEW_CMAP)
    cb = fig.colorbar(sm, ax=list(axes[0]), fraction=0.02, pad=0.01)
    cb.ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
    return path
