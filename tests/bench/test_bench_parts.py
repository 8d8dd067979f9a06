"""`neudon bench parts`: per-part error of a built-in room, with the sign of the offset along the GT normal."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh


@pytest.fixture(scope="module")
def tiny_room(tmp_path_factory):
    from neudon_core.synthetic.scenes import generate_scene

    out = tmp_path_factory.mktemp("room") / "scene"
    generate_scene(out, kind="room", n_views=6, width=24, height=24, spp=1, progress=False, test_every=3)
    return out


def _run_with_mesh(tmp_path, scene_dir, shift_norm_z: float):
    from neudon_core.scene.model import Scene

    scene = Scene.load(scene_dir)
    gt = trimesh.load(scene.gt_mesh_path(), process=False, force="mesh")
    v = np.asarray(gt.vertices, np.float64).copy()
    v[:, 2] += shift_norm_z / scene.normalization.scale  # a normalised shift in world units
    run = tmp_path / "run"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"scene": str(scene_dir), "status": "done", "step": 1}))
    trimesh.Trimesh(v, gt.faces, process=False).export(run / "mesh.ply")
    return run


def test_parts_of_the_truth_and_of_a_shifted_room(tiny_room, tmp_path):
    from neudon_core.bench.parts import PartsConfig, run_parts

    exact = run_parts(PartsConfig(run=str(_run_with_mesh(tmp_path / "a", tiny_room, 0.0)), n_points=20_000, views=1))
    parts = {r["part"]: r for r in exact["parts"]}
    assert {"floor", "walls", "ceiling", "table", "cabinet"} <= set(parts)
    assert all(r["within"] > 0.999 for r in exact["parts"])
    up = run_parts(PartsConfig(run=str(_run_with_mesh(tmp_path / "b", tiny_room, 0.02)), n_points=20_000, views=1))
    p = {r["part"]: r for r in up["parts"]}
    assert p["floor"]["median_signed"] == pytest.approx(0.02, abs=2e-3)  # raised floor: toward the cameras
    assert p["ceiling"]["median_signed"] == pytest.approx(-0.02, abs=2e-3)  # raised ceiling: away from them
    assert p["floor"]["within"] == 0.0 and p["walls"]["within"] > 0.9  # walls slide along themselves
    from pathlib import Path

    assert Path(up["picture"]).is_file()


def test_a_point_reference_is_refused_in_one_line(tiny_room, tmp_path):
    """icl_livingroom1's reference is a point cloud: a clear error, not an IndexError."""
    import shutil

    from neudon_core.bench.parts import PartsConfig, run_parts
    from neudon_core.errors import InputError
    from neudon_core.scene.model import Scene

    scene_dir = tmp_path / "scene"
    shutil.copytree(tiny_room, scene_dir)
    gt = Scene.load(scene_dir).gt_mesh_path()
    mesh = trimesh.load(gt, process=False, force="mesh")
    trimesh.PointCloud(np.asarray(mesh.vertices)).export(gt)
    run = _run_with_mesh(tmp_path / "a", tiny_room, 0.0)
    (run / "run.json").write_text(json.dumps({"scene": str(scene_dir), "status": "done", "step": 1}))
    with pytest.raises(InputError, match="no faces"):
        run_parts(PartsConfig(run=str(run), n_points=2000, views=1))
