"""`neudon eval` end to end on small files: run folders, mesh files, protocols, bad input (exit 2, one line)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from neudon_core.evaluate.run_folder import evaluate_run

CENTER = np.array([10.0, -4.0, 2.0])
SCALE = 0.25  # world sphere of radius 2 -> normalised radius 0.5


def write_ply_with_variance(path: Path, v: np.ndarray, f: np.ndarray, var: np.ndarray) -> None:
    """Binary PLY as `neudon mesh` writes it: xyz, sdf_variance, uchar rgb, faces."""
    n = len(v)
    dt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("sdf_variance", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert = np.zeros(n, dtype=dt)
    vert["x"], vert["y"], vert["z"] = np.asarray(v).T
    vert["sdf_variance"] = var
    face = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, f
    hdr = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property float sdf_variance\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    path.write_bytes(hdr.encode() + vert.tobytes() + face.tobytes())


def make_run(tmp: Path, bump: float = 0.02) -> Path:
    """A scene (world frame: sphere radius 2 at CENTER) and a run whose mesh is the sphere with a bump.

    The bump (radial offset `bump` in world units on the +x cap) is also the per-vertex variance, so the
    uncertainty ranks the error perfectly there.
    """
    scene = tmp / "scene"
    scene.mkdir(parents=True)
    gt = trimesh.creation.icosphere(subdivisions=5, radius=2.0)
    gt.apply_translation(CENTER)
    gt.export(scene / "gt.ply")
    c2w = np.eye(4)
    c2w[:3, 3] = CENTER + np.array([0, 0, -6.0])
    cam = {"width": 64, "height": 48, "fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 24.0, "c2w": c2w.tolist()}
    sj = {
        "format": "neudon-scene",
        "version": 1,
        "kind": "object",
        "normalization": {"center": CENTER.tolist(), "scale": SCALE},
        "gt_mesh": "gt.ply",
        "source": {},
        "frames": [{"file": "images/0.png", **cam, "split": "train"}],
    }
    (scene / "scene.json").write_text(json.dumps(sj))
    run = tmp / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"scene": str(scene)}))
    m = trimesh.creation.icosphere(subdivisions=4, radius=2.0)
    d = m.vertices / 2.0
    off = bump * np.clip(d[:, 0], 0, None) ** 4
    v = CENTER + d * (2.0 + off)[:, None]
    write_ply_with_variance(run / "mesh.ply", v, m.faces, off.astype(np.float32))
    return run


@pytest.fixture
def neudon(capsys, monkeypatch):
    """Run the CLI entry point in-process (same error handling as the installed `neudon`)."""
    from neudon_cli.app import main

    def call(*args: str) -> subprocess.CompletedProcess:
        monkeypatch.setattr(sys, "argv", ["neudon", *args])
        capsys.readouterr()
        try:
            main()
            rc = 0
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else 1
        cap = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, cap.out, cap.err)

    return call


def test_installed_entry_point_exits_2_on_bad_input(tmp_path):
    r = subprocess.run([sys.executable, "-m", "neudon_cli.app", "eval", str(tmp_path / "nothing.ply")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "nothing.ply" in r.stderr and "Traceback" not in r.stderr


def test_evaluate_run_normalised_frame_and_world(tmp_path):
    run = make_run(tmp_path)
    ev = evaluate_run(run, n_points=50_000, uncertainty=True)
    m = ev.metrics
    assert [a.threshold for a in m.at] == [0.005, 0.01] and m.threshold == 0.01
    assert m.info["frame"] == "normalized"
    # The bump reaches 0.02 world = 0.005 normalised: everything lies within 0.01 normalised.
    assert m.f1 > 0.99
    w = evaluate_run(run, frame="world", n_points=50_000).metrics
    assert w.threshold == pytest.approx(0.01 / SCALE)
    assert w.acc == pytest.approx(m.acc / SCALE, rel=0.02)
    assert w.f1 == pytest.approx(m.f1, abs=1e-3)
    sp = ev.sparsification
    assert sp is not None and sp.ause < 0.05 < sp.ause_random


def test_cli_run_writes_everything(tmp_path, neudon):
    run = make_run(tmp_path)
    r = neudon("eval", str(run), "--uncertainty", "--n-points", "20000")
    assert r.returncode == 0, r.stderr
    out = run / "eval"
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["geometry"]["info"]["frame"] == "normalized"
    assert {"ause", "mae", "oracle"} <= set(doc["sparsification"])
    for f in ("prf.png", "precision.ply", "recall.ply", "sparsification.png"):
        assert (out / f).is_file(), f
    assert "F1 @ 0.01" in r.stdout and "AUSE" in r.stdout  # result tables on stdout (eval ... > metrics.txt)
    assert "F1 @ 0.01" not in r.stderr


def test_cli_mesh_file_default_threshold(tmp_path, neudon):
    a = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    b = trimesh.creation.icosphere(subdivisions=3, radius=1.005)
    a.export(tmp_path / "a.ply")
    b.export(tmp_path / "b.ply")
    r = neudon("eval", str(tmp_path / "a.ply"), "--gt", str(tmp_path / "b.ply"), "--n-points", "20000")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "a_eval" / "metrics.json").read_text())["geometry"]
    assert doc["threshold"] == pytest.approx(0.01 * 2 * np.sqrt(3) * 1.005, rel=0.02)
    assert doc["f1"] == 1.0
    assert "1% of the GT bounding-box diagonal" in r.stderr


def one_error_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def test_cli_bad_input(tmp_path, neudon):
    a = trimesh.creation.icosphere(subdivisions=2)
    a.export(tmp_path / "a.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    assert "threshold" in one_error_line(neudon("eval", str(tmp_path / "a.ply"), "--gt", str(tmp_path / "a.ply"), "-t", "0"))
    assert "empty.ply" in one_error_line(neudon("eval", str(tmp_path / "empty.ply"), "--gt", str(tmp_path / "a.ply")))
    assert "--gt" in one_error_line(neudon("eval", str(tmp_path / "a.ply")))
    (tmp_path / "Barn").mkdir()
    line = one_error_line(
        neudon("eval", str(tmp_path / "a.ply"), "--protocol", "tnt", "--scene-dir", str(tmp_path / "Barn"), "--scene", "Barn", "--traj", str(tmp_path / "x.log"))
    )
    assert "Barn.ply" in line and "Barn.json" in line and "Barn_trans.txt" in line and "Barn_COLMAP_SfM.log" in line
    run = make_run(tmp_path / "r")
    (run / "mesh.ply").unlink()
    assert "neudon mesh" in one_error_line(neudon("eval", str(run)))


def test_cli_warns_when_frames_differ(tmp_path, neudon):
    a = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    a.export(tmp_path / "a.ply")
    a.apply_translation([50.0, 0, 0])
    a.export(tmp_path / "far.ply")
    r = neudon("eval", str(tmp_path / "far.ply"), "--gt", str(tmp_path / "a.ply"), "-t", "0.01", "--n-points", "5000", "--no-ply")
    assert r.returncode == 0
    assert "alignment is likely wrong" in r.stderr


def test_cli_tnt_protocol(tmp_path, neudon):
    from test_eval_tnt import NAME, make_scene, similarity

    import open3d as o3d

    M = similarity([0.2, -0.4, 0.1], 1.7, [1.0, 2.0, -3.0])
    d, rec, log = make_scene(tmp_path, M)
    o3d.io.write_point_cloud(str(tmp_path / "recon.ply"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rec.vertices)))
    r = neudon("eval", str(tmp_path / "recon.ply"), "--protocol", "tnt", "--scene-dir", str(d), "--scene", NAME, "--traj", str(log))
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "recon_eval" / "metrics.json").read_text())["geometry"]
    assert doc["threshold"] == 0.01 and doc["info"]["protocol"] == "tnt"
    assert doc["info"]["scale"] == pytest.approx(1 / 1.7, rel=1e-3)
    assert 0.5 < doc["f1"] < 1.0
    assert (tmp_path / "recon_eval" / "precision.ply").is_file()


def test_real_meshes_load_and_self_evaluate():
    from helpers import shared_data
    from neudon_core.evaluate.metrics import evaluate_surfaces
    from neudon_core.evaluate.surfaces import check_surface, load_surface

    for name in ("spot.ply", "bob.ply", "fandisk.obj"):
        s = check_surface(load_surface(shared_data("meshes", name)))
        assert s.is_mesh and s.area() > 0
        moved = s.transformed(lambda v: v + np.array([1e-3 * s.bbox_diagonal(), 0, 0]))
        m = evaluate_surfaces(moved, s, threshold=5e-3 * s.bbox_diagonal(), n_points=20_000)
        assert m.acc <= 1.1e-3 * s.bbox_diagonal() and m.f1 > 0.99


def test_evaluate_run_scannetpp_culls_to_the_scene_cameras(tmp_path):
    run = make_run(tmp_path, bump=0.0)
    m = evaluate_run(run, protocol="scannetpp").metrics  # default 200k points: spacing well below 0.025
    assert m.info["protocol"] == "scannetpp" and m.info["frame"] == "world" and m.threshold == 0.025
    # One camera in front of the sphere sees less than half of it; what it sees matches.
    assert 0.05 < m.info["kept_gt"] < 0.5 and 0.05 < m.info["kept_pred"] < 0.5
    assert m.f1 > 0.95


def test_tnt_log_found_for_run(tmp_path):
    from neudon_core.errors import InputError
    from neudon_core.evaluate.run_folder import tnt_log_for_run

    run = make_run(tmp_path)
    with pytest.raises(InputError, match="--traj"):
        tnt_log_for_run(run, "Barn")
    (tmp_path / "scene" / "Barn.log").write_text("")
    assert tnt_log_for_run(run, "Barn") == tmp_path / "scene" / "Barn.log"
