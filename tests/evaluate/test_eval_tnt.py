"""The Tanks and Temples protocol on a synthetic T&T-style scene folder with a known similarity."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from neudon_core.errors import InputError
from neudon_core.evaluate.surfaces import Surface, apply_transform
from neudon_core.evaluate.tnt import TNT_TAU, TntConfig, evaluate_tnt, read_crop_volume, scene_tau, similarity_parts, tnt_files
from neudon_core.scene.formats.tntlog import write_log

NAME = "Barn"  # any official scene name: its tau (0.01) is what the test runs at
SIZE = 0.4  # scene scale: keeps the GT samples denser than tau / 2 with few points


def similarity(rotvec, scale, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = scale * Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def move_pose(S: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """A camera-to-world pose seen through a similarity S (rotation part only, centre fully)."""
    R, _, _ = similarity_parts(S)
    out = np.eye(4)
    out[:3, :3] = R @ c2w[:3, :3]
    out[:3, 3] = apply_transform(S, c2w[:3, 3][None])[0]
    return out


def gt_shape() -> trimesh.Trimesh:
    """An asymmetric 'building': boxes of different sizes on a ground slab (ICP is well constrained)."""
    parts = [
        trimesh.creation.box([1.2, 0.8, 0.6], trimesh.transformations.translation_matrix([0, 0, 0.3])),
        trimesh.creation.box([0.4, 0.4, 0.9], trimesh.transformations.translation_matrix([0.45, 0.25, 0.45])),
        trimesh.creation.box([0.3, 0.5, 0.3], trimesh.transformations.translation_matrix([-0.7, -0.2, 0.15])),
        trimesh.creation.box([2.4, 2.0, 0.02], trimesh.transformations.translation_matrix([0.1, 0, -0.01])),
    ]
    return trimesh.util.concatenate(parts).apply_scale(SIZE)


def cameras_gt(n: int = 30) -> list[np.ndarray]:
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = SIZE * np.array([2.5 * np.cos(a), 2.0 * np.sin(a), 1.0 + 0.4 * np.sin(3 * a)])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        p = np.eye(4)
        p[:3, :3] = np.stack([x, y, z], 1)
        p[:3, 3] = c
        poses.append(p)
    return poses


def make_scene(root: Path, M: np.ndarray, seed: int = 0, keep_below: float = 0.55) -> tuple[Path, Surface, Path]:
    """T&T folder + a reconstruction (points, partial, noisy, with floaters) moved into a frame by M."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    shape = gt_shape()
    gt_pts, _ = trimesh.sample.sample_surface(shape, 100_000, seed=seed)
    d = root / NAME
    d.mkdir(parents=True, exist_ok=True)
    o3d.io.write_point_cloud(str(d / f"{NAME}.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(gt_pts)))
    # The crop volume cuts the ground slab at |x| > 1 and |y| > 0.8 (so cropping matters).
    poly = (SIZE * np.array([[-1.0, -0.8, 0], [1.0, -0.8, 0], [1.0, 0.8, 0], [-1.0, 0.8, 0]])).tolist()
    crop = {"class_name": "SelectionPolygonVolume", "orthogonal_axis": "Z", "axis_min": -0.1 * SIZE, "axis_max": SIZE,
            "bounding_polygon": poly, "version_major": 1, "version_minor": 0}
    (d / f"{NAME}.json").write_text(json.dumps(crop))
    # COLMAP frame: GT = A * colmap; NAME_trans.txt holds A.
    A = similarity([0.3, -0.2, 0.9], 2.5, [0.4, -1.0, 0.2])
    np.savetxt(d / f"{NAME}_trans.txt", A)
    Ainv = np.linalg.inv(A)
    cams = cameras_gt()
    write_log(d / f"{NAME}_COLMAP_SfM.log", [move_pose(Ainv, p) for p in cams])
    # Reconstruction: a fresh sample of the surface, noisy, missing x > 0.55, plus floaters outside the crop.
    rec, _ = trimesh.sample.sample_surface(shape, 100_000, seed=seed + 7)
    rec = rec[rec[:, 0] < keep_below * SIZE]
    rec = rec + rng.normal(0, 0.003, rec.shape)
    floaters = SIZE * rng.uniform([-2, -2, 1.5], [2, 2, 2.5], (2000, 3))
    rec = np.concatenate([rec, floaters])
    rec_log = root / f"{NAME}_recon.log"
    # Camera centres of the reconstruction are estimated, so a little noise on them too.
    noisy = [p.copy() for p in cams]
    for p in noisy:
        p[:3, 3] += rng.normal(0, 0.002, 3)
    write_log(rec_log, [move_pose(M, p) for p in noisy])
    return d, Surface(apply_transform(M, rec), None, path=root / "recon.ply"), rec_log


def rotation_error_deg(R1: np.ndarray, R2: np.ndarray) -> float:
    c = (np.trace(R1 @ R2.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def test_tnt_recovers_similarity_and_matches_unmoved(tmp_path):
    M = similarity([-0.5, 1.1, 0.4], 0.37, [3.0, -2.0, 5.0])
    d0, rec0, log0 = make_scene(tmp_path / "unmoved", np.eye(4))
    d1, rec1, log1 = make_scene(tmp_path / "moved", M)
    m0 = evaluate_tnt(rec0, log0, d0, NAME)
    m1 = evaluate_tnt(rec1, log1, d1, NAME)
    assert m0.threshold == TNT_TAU[NAME]

    T = np.asarray(m1.info["transform"])
    R, s, _ = similarity_parts(T)
    Re, se, _ = similarity_parts(np.linalg.inv(M))
    assert rotation_error_deg(R, Re) < 0.5
    assert abs(s / se - 1) < 1e-2
    # The recovered transform brings the reconstruction back onto the GT frame.
    probe = SIZE * np.array([[0.5, 0.3, 0.2], [-0.8, 0.1, 0.6]])
    assert np.abs(apply_transform(T @ M, probe) - probe).max() < 0.5 * TNT_TAU[NAME]

    # The reconstruction misses x > 0.55: recall clearly below 1, precision high (floaters cropped away).
    assert 0.3 < m0.recall < 0.9 and m0.precision > 0.9
    assert abs(m1.f1 - m0.f1) < 0.01
    assert len(m0.info["icp"]) == 3
    assert m1.info["scale"] == pytest.approx(1 / 0.37, rel=1e-2)

    # The intended ICP criteria (not one iteration per saturated stage) refine further on a near-complete scene.
    mi = evaluate_tnt(rec1, log1, d1, NAME, cfg=TntConfig.intended())
    Ri, _, _ = similarity_parts(np.asarray(mi.info["transform"]))
    assert rotation_error_deg(Ri, Re) < rotation_error_deg(R, Re)


def test_tnt_partial_reconstruction_keeps_its_scale_and_is_reproducible(tmp_path, capsys):
    """Half the GT: the default (toolbox) criteria recover the similarity; the same seed gives the same F."""
    M = similarity([0.2, -0.4, 1.0], 1.05, [0.5, 0.2, -0.3])
    d, rec, log = make_scene(tmp_path / "half", M, keep_below=0.0)
    a = evaluate_tnt(rec, log, d, NAME, seed=3)
    b = evaluate_tnt(rec, log, d, NAME, seed=3)
    R, s, _ = similarity_parts(np.asarray(a.info["transform"]))
    Re, se, _ = similarity_parts(np.linalg.inv(M))
    assert abs(s / se - 1) < 0.01 and rotation_error_deg(R, Re) < 0.5
    assert a.f1 == b.f1 and a.info["transform"] == b.info["transform"] and a.info["seed"] == 3
    assert abs(a.info["scale_drift"]) < 0.03 and "ICP changed" not in capsys.readouterr().err


def test_tnt_warns_when_icp_moves_the_scale(tmp_path, capsys, monkeypatch):
    from neudon_core.evaluate import tnt

    d, rec, log = make_scene(tmp_path / "s", np.eye(4))
    orig = tnt.refine_alignment

    def shrinking(recon_pcd, gt_pcd, init, vol, tau, cfg):
        T, info = orig(recon_pcd, gt_pcd, init, vol, tau, cfg)
        return similarity([0, 0, 0], 0.9, [0, 0, 0]) @ T, info

    monkeypatch.setattr(tnt, "refine_alignment", shrinking)
    m = evaluate_tnt(rec, log, d, NAME)
    assert m.info["scale_drift"] == pytest.approx(-0.1, abs=0.01)
    assert "ICP changed the trajectory alignment's scale by -10" in capsys.readouterr().err.replace("\n", " ")


def test_tnt_missing_files_listed_by_name(tmp_path):
    d = tmp_path / NAME
    d.mkdir()
    (d / f"{NAME}.ply").write_text("ply\n")
    with pytest.raises(InputError) as e:
        tnt_files(d, NAME)
    msg = str(e.value)
    for f in (f"{NAME}.json", f"{NAME}_trans.txt", f"{NAME}_COLMAP_SfM.log"):
        assert f in msg
    assert f"{NAME}.ply," not in msg
    with pytest.raises(InputError, match="does not exist"):
        tnt_files(tmp_path / "nowhere", NAME)


def test_tnt_bad_inputs(tmp_path):
    d, rec, log = make_scene(tmp_path, np.eye(4))
    with pytest.raises(InputError, match="no official tau"):
        scene_tau("Unknown")
    assert scene_tau("Unknown", 0.02) == 0.02
    short = tmp_path / "short.log"
    write_log(short, cameras_gt(10))
    with pytest.raises(InputError, match="10 cameras.*30"):
        evaluate_tnt(rec, short, d, NAME)
    (d / f"{NAME}.json").write_text(json.dumps({"orthogonal_axis": "Z"}))
    with pytest.raises(InputError, match="bounding_polygon"):
        read_crop_volume(d / f"{NAME}.json")
    with pytest.raises(InputError, match="threshold"):
        evaluate_tnt(rec, log, d, NAME, tau=-1.0)
