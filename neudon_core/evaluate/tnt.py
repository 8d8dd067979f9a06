"""The official Tanks and Temples evaluation, on the files the dataset distributes, with today's open3d.

Procedure (python_toolbox/evaluation of the T&T repository, reproduced step by step):
1. Trajectory registration: the reconstruction's camera centres (its `.log`) are registered to the GT
   SfM camera centres (`NAME_COLMAP_SfM.log` mapped by `NAME_trans.txt` into the GT frame) by RANSAC on
   the index correspondences i <-> i, similarity (with scale), 6 points per hypothesis, inlier distance 0.2.
2. Three ICP refinements with scale, each on both clouds cropped by `NAME.json` and downsampled:
   voxel tau / max distance 80 tau, voxel tau/2 / 20 tau, then uniform (<= 4M points) / 2 tau.
3. Evaluation: the reconstruction moved by the final transform, both cropped, voxel-downsampled at tau/2;
   precision / recall = share of nearest distances strictly below tau, F = 2PR/(P+R).

ICP convergence: the toolbox calls `ICPConvergenceCriteria(1e-6, max_itr)` positionally, which open3d
reads as relative_fitness=1e-6, relative_rmse=max_itr, max_iteration=30. Since open3d stops when both
the fitness and the rmse change less than those, a stage whose fitness is saturated (every point an
inlier, usual at 80 tau) stops after ONE iteration. That is the default here, because published F-scores
come from it, and because what the call seems to mean (both tolerances 1e-6, 20 iterations;
`TntConfig.intended()`, `--tnt-icp intended`) lets scaled point-to-point ICP at 80 tau shrink a partial
reconstruction onto the part it covers (half the GT: scale 0.62 for a true 1.05, F 0.27 vs 0.63). A scale
change of more than 3 % between the trajectory alignment and the last ICP stage is reported as a warning.

The trajectory RANSAC is ours (numpy, seeded): open3d >= 0.12 stops at the first hypothesis whose inliers
are all the cameras, and its threads make the result differ between calls with one seed.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..jsonfile import read_json
from ..progress import console
from ..scene.formats.tntlog import read_log
from .metrics import GeometryMetrics, check_threshold, metrics_from_distances, nearest_distances, warn_if_frames_differ
from .surfaces import Surface, sample_points

# Per-scene tau (METHOD.md, "Meshes and metrics"; the toolbox's scenes_tau_dict for the training set).
TNT_TAU: dict[str, float] = {
    "Barn": 0.01,
    "Caterpillar": 0.005,
    "Church": 0.025,
    "Courthouse": 0.025,
    "Ignatius": 0.003,
    "Meetingroom": 0.01,
    "Truck": 0.005,
}


@dataclass
class TntConfig:
    ransac_distance: float = 0.2  # inlier distance of the trajectory RANSAC, GT units (toolbox: 0.2)
    ransac_n: int = 6
    ransac_max_iteration: int = 100_000
    ransac_confidence: float = 0.999
    icp_relative_fitness: float = 1e-6
    icp_relative_rmse: float = 20.0  # what open3d reads from the toolbox's positional call (module docstring)
    icp_max_iteration: int = 30  # likewise
    scale_drift_warn: float = 0.03  # warn when ICP moves the RANSAC scale by more than this share
    max_points_uniform: int = 4_000_000  # stage 3 uniform downsampling cap (toolbox MAX_POINT_NUMBER)
    max_trajectory: int = 1600  # longer logs need the toolbox's video mapping file (not supported)
    curve_stretch: float = 5.0  # P/R curves up to 5 tau in steps of tau/100, like the toolbox plots
    curve_steps: int = 500
    seed: int = 0

    @staticmethod
    def toolbox_effective(**kw: Any) -> "TntConfig":
        """ICP criteria exactly as open3d reads the toolbox's positional call (the default)."""
        return TntConfig(icp_relative_rmse=20.0, icp_max_iteration=30, **kw)

    @staticmethod
    def intended(**kw: Any) -> "TntConfig":
        """The criteria the toolbox's call seems to mean: tighter on full reconstructions, unsafe on partial ones."""
        return TntConfig(icp_relative_rmse=1e-6, icp_max_iteration=20, **kw)


@dataclass
class TntFiles:
    gt_ply: Path
    crop_json: Path
    trans_txt: Path
    colmap_log: Path


def tnt_files(scene_dir: str | Path, name: str) -> TntFiles:
    """The four files of a T&T scene folder; one error listing every missing one by name."""
    d = Path(scene_dir)
    if not d.is_dir():
        raise InputError(f"{d}: Tanks and Temples scene folder does not exist")
    files = TntFiles(d / f"{name}.ply", d / f"{name}.json", d / f"{name}_trans.txt", d / f"{name}_COLMAP_SfM.log")
    missing = [p.name for p in asdict(files).values() if not Path(p).is_file()]
    if missing:
        raise InputError(f"{d}: Tanks and Temples scene folder lacks {', '.join(missing)}")
    return files


def scene_tau(name: str, tau: float | None = None) -> float:
    if tau is not None:
        return check_threshold(tau, "--threshold")
    if name not in TNT_TAU:
        raise InputError(
            f"scene {name!r}: no official tau for it (known: {', '.join(TNT_TAU)}); pass --threshold"
        )
    return TNT_TAU[name]


def read_alignment(path: str | Path) -> np.ndarray:
    """`NAME_trans.txt`: the 4x4 that maps the COLMAP SfM frame into the GT frame."""
    path = Path(path)
    try:
        m = np.loadtxt(path, dtype=np.float64)
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: unreadable alignment matrix ({e})") from None
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise InputError(f"{path}: expected a finite 4x4 matrix, got shape {m.shape}")
    return m


def read_crop_volume(path: str | Path):
    """`NAME.json` as an open3d SelectionPolygonVolume (validated first, so errors name the problem)."""
    import open3d as o3d

    path = Path(path)
    d = read_json(path, "crop volume", expect=None)
    need = ("bounding_polygon", "orthogonal_axis", "axis_min", "axis_max")
    missing = [k for k in need if not isinstance(d, dict) or k not in d]
    if missing:
        raise InputError(f"{path}: crop volume lacks {', '.join(missing)}")
    poly = np.asarray(d["bounding_polygon"], dtype=np.float64)
    if poly.ndim != 2 or poly.shape[1] != 3 or len(poly) < 3:
        raise InputError(f"{path}: bounding_polygon must be a list of at least three [x, y, z] points")
    if str(d["orthogonal_axis"]).upper() not in ("X", "Y", "Z"):
        raise InputError(f"{path}: orthogonal_axis must be X, Y or Z, got {d['orthogonal_axis']!r}")
    if not float(d["axis_min"]) < float(d["axis_max"]):
        raise InputError(f"{path}: axis_min must be below axis_max")
    vol = o3d.visualization.SelectionPolygonVolume()
    vol.orthogonal_axis = str(d["orthogonal_axis"]).upper()
    vol.axis_min, vol.axis_max = float(d["axis_min"]), float(d["axis_max"])
    vol.bounding_polygon = o3d.utility.Vector3dVector(poly)
    return vol


def _pcd(points: np.ndarray):
    import open3d as o3d

    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))


def trajectory_alignment(
    recon_poses: list[np.ndarray], gt_colmap_poses: list[np.ndarray], gt_trans: np.ndarray, cfg: TntConfig = TntConfig()
) -> tuple[np.ndarray, float]:
    """Similarity (4x4) taking the reconstruction's frame to the GT frame, from camera centres; and the
    RANSAC inlier share of the cameras. Deterministic for cfg.seed (see the module docstring)."""
    from .ransac import ransac_similarity

    src = np.stack([p[:3, 3] for p in recon_poses])
    dst = np.stack([p[:3, 3] for p in gt_colmap_poses]) @ gt_trans[:3, :3].T + gt_trans[:3, 3]
    return ransac_similarity(src, dst, cfg.ransac_distance, cfg.ransac_n, cfg.ransac_max_iteration,
                             cfg.ransac_confidence, cfg.seed)


def crop_and_downsample(pcd, vol, voxel: float | None, trans: np.ndarray = np.eye(4), max_points: int | None = None):
    """Move, crop to the T&T volume, then voxel (voxel given) or uniform (max_points given) downsample."""
    p = copy.deepcopy(pcd)
    p.transform(trans)
    p = vol.crop_point_cloud(p)
    if voxel is not None:
        return p.voxel_down_sample(voxel)
    if max_points is not None and len(p.points) > max_points:
        return p.uniform_down_sample(int(round(len(p.points) / float(max_points))))
    return p


def refine_alignment(recon_pcd, gt_pcd, init: np.ndarray, vol, tau: float, cfg: TntConfig = TntConfig()) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """The toolbox's three ICP refinements with scale; returns the final transform and per-stage info."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    stages = [
        ("voxel tau", tau, 80 * tau, None),
        ("voxel tau/2", tau / 2, 20 * tau, None),
        ("uniform", None, 2 * tau, cfg.max_points_uniform),
    ]
    T = np.asarray(init, dtype=np.float64)
    info = []
    for label, voxel, dist, cap in stages:
        s = crop_and_downsample(recon_pcd, vol, voxel, T, cap)
        t = crop_and_downsample(gt_pcd, vol, voxel, np.eye(4), cap)
        if len(s.points) == 0 or len(t.points) == 0:
            raise InputError(
                "T&T: nothing left inside the crop volume after alignment "
                f"({len(s.points)} reconstruction / {len(t.points)} GT points): the alignment is likely wrong"
            )
        r = reg.registration_icp(
            s,
            t,
            dist,
            np.eye(4),
            reg.TransformationEstimationPointToPoint(with_scaling=True),
            reg.ICPConvergenceCriteria(
                relative_fitness=cfg.icp_relative_fitness,
                relative_rmse=cfg.icp_relative_rmse,
                max_iteration=cfg.icp_max_iteration,
            ),
        )
        T = np.asarray(r.transformation) @ T
        info.append(
            {
                "stage": label,
                "voxel": voxel,
                "max_distance": dist,
                "points": [len(s.points), len(t.points)],
                "fitness": float(r.fitness),
                "inlier_rmse": float(r.inlier_rmse),
            }
        )
    return T, info


def similarity_parts(T: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Split a 4x4 similarity into rotation, scale and translation."""
    A = np.asarray(T, dtype=np.float64)[:3, :3]
    s = float(np.cbrt(np.linalg.det(A)))
    return A / s, s, np.asarray(T)[:3, 3].copy()


def evaluate_tnt(
    recon: Surface,
    recon_log: str | Path,
    scene_dir: str | Path,
    name: str,
    tau: float | None = None,
    n_points: int | None = None,
    density: float | None = None,
    seed: int = 0,
    cfg: TntConfig | None = None,
    gt_points: np.ndarray | None = None,
) -> GeometryMetrics:
    """Run the whole protocol. A mesh is evaluated by its vertices (what the toolbox reads from a mesh
    PLY) unless `n_points` / `density` ask for area-uniform samples."""
    import open3d as o3d

    cfg = cfg or TntConfig(seed=seed)
    files = tnt_files(scene_dir, name)
    tau = scene_tau(name, tau)
    recon_log = Path(recon_log)
    recon_traj = read_log(recon_log)
    gt_traj = read_log(files.colmap_log)
    if len(recon_traj) != len(gt_traj):
        raise InputError(
            f"{recon_log}: {len(recon_traj)} cameras, but {files.colmap_log.name} has {len(gt_traj)}; "
            "the trajectories must list the same images in the same order"
        )
    if len(recon_traj) > cfg.max_trajectory:
        raise InputError(f"{recon_log}: {len(recon_traj)} cameras; logs of more than {cfg.max_trajectory} video frames are not supported")
    if len(recon_traj) < cfg.ransac_n:
        raise InputError(f"{recon_log}: {len(recon_traj)} cameras, need at least {cfg.ransac_n} to align")
    gt_trans = read_alignment(files.trans_txt)
    vol = read_crop_volume(files.crop_json)
    if gt_points is None:
        gt_pcd = o3d.io.read_point_cloud(str(files.gt_ply))
        if len(gt_pcd.points) == 0:
            raise InputError(f"{files.gt_ply}: ground-truth point cloud is empty or unreadable")
    else:
        gt_pcd = _pcd(gt_points)
    if recon.is_mesh and n_points is None and density is None:
        rec_pts = recon.vertices
    else:
        rec_pts = sample_points(recon, n_points, density, seed)
    rec_pcd = _pcd(rec_pts)

    T0, inliers = trajectory_alignment(recon_traj, gt_traj, gt_trans, cfg)
    if inliers < 0.5:
        console.print(
            f"[yellow]warning:[/] {recon_log}: only {100 * inliers:.0f}% of the cameras agree with {files.colmap_log.name} "
            "after alignment: the trajectory alignment is likely wrong",
            highlight=False,
            soft_wrap=True,
        )
    T, stages = refine_alignment(rec_pcd, gt_pcd, T0, vol, tau, cfg)
    drift = similarity_parts(T)[1] / similarity_parts(T0)[1] - 1.0
    if abs(drift) > cfg.scale_drift_warn:
        console.print(
            f"[yellow]warning:[/] {recon_log}: ICP changed the trajectory alignment's scale by {100 * drift:+.1f}%; "
            "a partial reconstruction can be shrunk onto the part it covers (check the transform in the report)",
            highlight=False,
            soft_wrap=True,
        )

    s = crop_and_downsample(rec_pcd, vol, tau / 2, T)
    t = crop_and_downsample(gt_pcd, vol, tau / 2)
    if len(s.points) == 0 or len(t.points) == 0:
        raise InputError("T&T: nothing left inside the crop volume to evaluate: the alignment is likely wrong")
    ps, pt = np.asarray(s.points), np.asarray(t.points)
    d_pred, d_gt = nearest_distances(ps, pt), nearest_distances(pt, ps)
    m = metrics_from_distances(d_pred, d_gt, tau, curve_stretch=cfg.curve_stretch, curve_steps=cfg.curve_steps)
    m.points_pred, m.points_gt, m.dist_pred, m.dist_gt = ps, pt, d_pred, d_gt
    _, sc, _ = similarity_parts(T)
    m.info.update(
        {
            "protocol": "tnt",
            "scene": name,
            "tau": tau,
            "recon": recon.name,
            "recon_log": str(recon_log),
            "files": {k: str(v) for k, v in asdict(files).items()},
            "trajectory_transform": T0.tolist(),
            "trajectory_inliers": inliers,
            "transform": T.tolist(),
            "scale": sc,
            "scale_drift": drift,
            "icp": stages,
            "icp_criteria": {"relative_fitness": cfg.icp_relative_fitness, "relative_rmse": cfg.icp_relative_rmse,
                             "max_iteration": cfg.icp_max_iteration},
            "seed": cfg.seed,
        }
    )
    warn_if_frames_differ(m)
    return m
