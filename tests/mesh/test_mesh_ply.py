"""The PLY opens in trimesh and open3d with colours, and the sdf_variance property survives."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

from neudon_core.mesh import extract_mesh, read_ply, write_ply
from neudon_core.mesh.analytic import TorusSDF
from neudon_core.scene.model import Normalization


def test_ply_round_trip_trimesh_open3d_and_variance(tmp_path):
    field = TorusSDF()
    r = extract_mesh(field, res=40, block=16, progress=False)
    norm = Normalization(center=np.array([1.5, -2.0, 0.25]), scale=0.4)
    world = norm.to_world(r.vertices)
    p = write_ply(tmp_path / "mesh.ply", world, r.faces, r.colors, r.variance)
    assert not list(tmp_path.glob(".mesh.tmp-*"))  # atomic write left no temp file

    tm = trimesh.load(p, process=False)
    assert len(tm.vertices) == len(world) and len(tm.faces) == len(r.faces)
    np.testing.assert_allclose(tm.vertices, world, atol=1e-5)
    np.testing.assert_array_equal(tm.visual.vertex_colors[:, :3], r.colors)
    raw = tm.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(raw["sdf_variance"].reshape(-1), r.variance)
    assert tm.is_watertight and tm.volume > 0  # world frame keeps the orientation

    om = o3d.io.read_triangle_mesh(str(p))
    assert om.has_vertex_colors()
    np.testing.assert_allclose(np.asarray(om.vertex_colors), r.colors / 255.0, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(om.triangles), r.faces)

    mine = read_ply(p)
    np.testing.assert_array_equal(mine["sdf_variance"], r.variance)
    np.testing.assert_array_equal(np.stack([mine["red"], mine["green"], mine["blue"]], 1), r.colors)
    # the variance belongs to the vertex: recompute it from world -> normalised coordinates
    import torch

    back = norm.to_normalized(mine["vertices"])
    expect = field.variance(torch.from_numpy(back).float()).numpy()
    np.testing.assert_allclose(mine["sdf_variance"], expect, rtol=1e-4)


def test_ply_without_attributes(tmp_path):
    r = extract_mesh(TorusSDF(), res=24, colors=False, uncertainty=False, progress=False)
    p = write_ply(tmp_path / "plain.ply", r.vertices, r.faces)
    tm = trimesh.load(p, process=False)
    assert len(tm.faces) == len(r.faces)
    assert "sdf_variance" not in read_ply(p)
