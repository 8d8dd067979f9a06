"""Sparse points from known poses: what a room's normalisation needs when the reader brings none."""

from __future__ import annotations

import numpy as np

from helpers import shared_data
from neudon_core.scene.triangulate import view_pairs


def test_view_pairs_join_neighbours_looking_alike(tmp_path):
    from neudon_core.scene.model import Camera, Frame

    def cam(x, yaw):
        c2w = np.eye(4)
        c, s = np.cos(yaw), np.sin(yaw)
        c2w[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        c2w[0, 3] = x
        return Frame(file="x.png", camera=Camera(64, 48, 50.0, 50.0, 32.0, 24.0, c2w))

    frames = [cam(0.0, 0.0), cam(0.1, 0.1), cam(0.2, 0.0), cam(0.05, np.pi)]  # the last looks the other way
    pairs = view_pairs(frames, k=2)
    assert (0, 1) in pairs and (1, 2) in pairs and not any(3 in p for p in pairs)


def test_icl_room_gets_its_extent_from_triangulated_points(tmp_path):
    """transforms.json brings poses, no points: the reference scan must land inside the [-1, 1]^3 box."""
    import trimesh

    from neudon_core.scene.formats import ReaderOptions, read_scene

    src = shared_data("icl_livingroom1")
    sc = read_scene("transforms", src / "transforms.json", tmp_path / "scene", ReaderOptions(kind="indoor"))
    assert "triangulated" in sc.source.get("points_from", "") and sc.source["num_points"] > 1000
    p = sc.normalization.to_normalized(np.asarray(trimesh.load(src / "reference_points.ply").vertices))
    assert np.mean(np.all(np.abs(p) <= 1.0, axis=1)) > 0.97  # the cameras' box alone held 21 %
