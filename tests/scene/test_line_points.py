"""Points on the photos' 3D lines (scene/line_points.py, issue 17): exact geometry, and the built-in room."""

from __future__ import annotations

import numpy as np
import pytest

from neudon_core.scene.line_points import line_points
from neudon_core.scene.vanishing import Segments


def _seen(centers, a, b) -> list[Segments]:
    """Each camera sees the 3D segment a-b: end rays and the plane through them."""
    out = []
    for c in centers:
        d1, d2 = (a - c) / np.linalg.norm(a - c), (b - c) / np.linalg.norm(b - c)
        m = np.cross(d1, d2)
        out.append(Segments(m[None] / np.linalg.norm(m), np.array([50.0]), d1[None], d2[None], c))
    return out


def test_a_vertical_line_seen_from_twelve_cameras_is_found_where_it_is():
    rng = np.random.default_rng(0)
    ang = rng.uniform(0, 2 * np.pi, 12)
    centers = np.c_[0.8 * np.cos(ang), 0.8 * np.sin(ang), rng.uniform(-0.2, 0.2, 12)]
    a, b = np.array([0.3, -0.2, -0.4]), np.array([0.3, -0.2, 0.5])
    segs = _seen(centers, a, b)
    pts, lines = line_points(segs, np.eye(3), lambda x: x)
    assert len(lines) == 1 and lines[0].axis == 2 and lines[0].views == 12
    assert np.abs(pts[:, :2] - [0.3, -0.2]).max() < 1e-3  # on the line
    assert pts[:, 2].min() == pytest.approx(-0.4, abs=0.011) and pts[:, 2].max() == pytest.approx(0.5, abs=0.011)


def test_half_lines_that_do_not_meet_make_no_line():
    """Twelve cameras each seeing a different vertical line (no two the same): nothing is triangulated."""
    rng = np.random.default_rng(1)
    segs = []
    for k in range(12):
        c = np.r_[rng.uniform(-0.5, 0.5, 2), 0.0]
        x = np.r_[rng.uniform(-0.9, 0.9, 2), 0.0]
        segs += _seen([c], x + [0, 0, -0.3], x + [0, 0, 0.3])
    pts, lines = line_points(segs, np.eye(3), lambda x: x)
    assert len(lines) == 0 and len(pts) == 0


@pytest.fixture(scope="module")
def room(room48_dir):
    from neudon_core.scene.model import Scene

    return Scene.load(room48_dir)


def test_the_room_junctions_are_on_its_surface(room):
    import trimesh

    from neudon_core.bench.parts import closest_points
    from neudon_core.scene.line_points import scene_line_points

    pts, note = scene_line_points(room, room.frames)
    assert len(pts) > 200 and "3D lines" in note
    nz = room.normalization
    gt = trimesh.load(room.gt_mesh_path(), process=False, force="mesh")
    p = nz.to_normalized(pts)
    d = np.linalg.norm(closest_points(nz.to_normalized(np.asarray(gt.vertices)), gt.faces, p) - p, axis=1)
    assert np.median(d) < 0.006 and np.mean(d < 0.02) > 0.8


def test_geo_neus_points_can_come_from_the_lines(room):
    from neudon_core.method.config import resolve_config
    from neudon_core.train.multiview import _normalised_points

    pts, note = _normalised_points(room, "cpu", "lines")
    assert pts.shape[0] > 200 and pts.abs().max() <= 1.0 and "3D lines" in note
    cfg = resolve_config("baseline", "cpu", 10, ["loss.points=0.1", "loss.points_from=lines"])
    assert cfg.loss.points_from == "lines"
    with pytest.raises(Exception, match="points_from"):
        resolve_config("baseline", "cpu", 10, ["loss.points_from=sift"])
