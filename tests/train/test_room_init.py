"""A room's starting shape from its photos' 3D lines (train/room_init.py, issue 17)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neudon_core.train.room_init import RoomBox, box_sdf, fit_to_box, room_box


def _rotation(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _edge_points(lo, hi, axes, step=0.01) -> np.ndarray:
    """Points every `step` on the 12 edges of the box [lo, hi] (coordinates along `axes`)."""
    out = []
    for j in range(3):
        k, m = [i for i in range(3) if i != j]
        t = np.arange(lo[j], hi[j], step)
        for a in (lo[k], hi[k]):
            for b in (lo[m], hi[m]):
                q = np.zeros((len(t), 3))
                q[:, j], q[:, k], q[:, m] = t, a, b
                out.append(q)
    return np.concatenate(out) @ axes.T


def test_box_sdf_is_the_distance_to_the_nearest_face_inside_and_negative_outside():
    box = RoomBox(_rotation(30), np.array([-0.6, -0.8, -0.4]), np.array([0.7, 0.9, 0.5]), (True,) * 6)
    a = torch.tensor(box.axes, dtype=torch.float64)
    q = torch.tensor([[0.0, 0.0, 0.0], [0.7, 0.0, 0.0], [0.0, 0.0, -0.3], [0.9, 0.0, 0.0], [0.9, 1.1, 0.0]],
                     dtype=torch.float64)
    f = box_sdf(q @ a.T, box)
    assert f.tolist() == pytest.approx([0.4, 0.0, 0.1, -0.2, -np.hypot(0.2, 0.2)], abs=1e-9)


def test_faces_come_from_the_outermost_cluster_of_line_points_beyond_the_cameras():
    axes = _rotation(20)
    lo, hi = np.array([-0.75, -0.95, -0.5]), np.array([0.75, 0.95, 0.5])
    pts = _edge_points(lo, hi, axes)
    # a ghost cluster between the cameras and the +x wall, and a lone outlier beyond it
    ghost = np.c_[np.full(40, 0.55), np.linspace(-0.2, 0.2, 40), np.zeros(40)] @ axes.T
    pts = np.concatenate([pts, ghost, np.array([[1.2, 0.0, 0.0]]) @ axes.T])
    cams = np.random.default_rng(0).uniform([-0.4, -0.5, -0.2], [0.4, 0.5, 0.2], (30, 3)) @ axes.T
    box = room_box(pts, axes, cams, fallback=0.9)
    assert all(box.from_lines)
    np.testing.assert_allclose(box.lo, lo, atol=0.011)
    np.testing.assert_allclose(box.hi, hi, atol=0.011)


def test_a_side_without_lines_keeps_the_fallback_and_every_camera_stays_inside():
    axes = np.eye(3)
    lo, hi = np.array([-0.75, -0.95, -0.5]), np.array([0.75, 0.95, 0.5])
    pts = _edge_points(lo, hi, axes)
    pts = pts[pts[:, 2] < 0.4]  # the ceiling's junctions unseen (no line points near z = 0.5)
    cams = np.array([[0.0, 0.0, 0.0], [0.72, 0.0, 0.1]])  # one camera 0.03 from the +x wall
    box = room_box(pts, axes, cams, fallback=0.9)
    assert box.from_lines[5] is False and box.hi[2] == pytest.approx(0.9)
    assert box.hi[0] == pytest.approx(0.72 + 0.05)  # pushed out to the camera plus the margin
    inside = box_sdf(torch.tensor(cams, dtype=torch.float64), box)
    assert bool((inside >= 0.05 - 1e-9).all())


def test_a_side_without_a_cluster_goes_where_the_lines_toward_it_end():
    axes = np.eye(3)
    lo, hi = np.array([-0.75, -0.95, -0.5]), np.array([0.75, 0.95, 0.5])
    pts = _edge_points(lo, hi, axes)
    pts = pts[pts[:, 0] < 0.7]  # no junction on the +x wall; the lines along x stop at 0.69 and 0.76
    cams = np.zeros((1, 3))
    ends = [np.array([-0.75, 0.69, -0.74, 0.76]), np.array([-0.95, 0.95]), np.array([-0.5, 0.5])]
    box = room_box(pts, axes, cams, fallback=0.9, ends=ends)
    assert box.from_lines[1] is False and box.hi[0] == pytest.approx(0.76 + 0.03)  # the farthest end, not the nearest
    far = [np.array([-0.75, 1.4]), *ends[1:]]
    assert room_box(pts, axes, cams, fallback=0.9, ends=far).hi[0] == pytest.approx(0.9)  # never past the sphere


def test_the_geometry_network_is_fitted_to_the_box():
    from neudon_core.fields.encoding import HashGridConfig
    from neudon_core.fields.geometry import GeometryNet

    torch.manual_seed(0)
    net = GeometryNet(HashGridConfig(n_levels=4, n_features=2, log2_table=12, base_res=8, finest_res=64), hidden=32,
                      z_dim=8, sphere_radius=0.9, inside_out=True)
    box = RoomBox(np.eye(3), np.array([-0.6, -0.8, -0.4]), np.array([0.7, 0.9, 0.5]), (True,) * 6)
    err = fit_to_box(net, box, torch.device("cpu"), steps=150)
    assert err < 0.02
    t = torch.linspace(0.0, 1.0, 201, dtype=torch.float32)
    with torch.no_grad():
        f = net.sdf(torch.stack([t, torch.zeros_like(t), torch.zeros_like(t)], -1))  # along +x from the centre
    zero = float(t[int(torch.nonzero(f < 0)[0])])
    assert zero == pytest.approx(0.7, abs=0.02)


@pytest.fixture(scope="module")
def room(room48_dir):
    from neudon_core.scene.model import Scene

    return Scene.load(room48_dir)


def test_the_built_in_room_starts_as_its_own_box(room):
    import trimesh

    from neudon_core.train.room_init import room_init

    box, note = room_init(room, fallback=1.0)
    assert box is not None and "3D lines" in note
    gt = trimesh.load(room.gt_mesh_path(), process=False, force="mesh")
    q = room.normalization.to_normalized(np.asarray(gt.vertices)) @ box.axes
    truth = np.stack([q.min(0), q.max(0)], 1).reshape(-1)  # lo_0, hi_0, lo_1, ...
    faces = np.stack([box.lo, box.hi], 1).reshape(-1)
    placed = np.array(box.from_lines)
    assert placed.sum() >= 4
    np.testing.assert_allclose(faces[placed], truth[placed], atol=0.012)
    assert np.all(np.abs(faces[~placed]) >= np.abs(truth[~placed]) - 0.012)  # the others: not inside the room


def test_a_new_manhattan_run_starts_from_the_box_and_every_camera_in_free_space(room, monkeypatch):
    from neudon_core.method.config import resolve_config
    from neudon_core.train import room_init
    from neudon_core.train.trainer import Trainer

    monkeypatch.setattr(room_init, "FIT_STEPS", 100)  # the fit itself is tested above

    cfg = resolve_config("manhattan", "cpu", 10)
    assert cfg.model.indoor_init == "box" and cfg.loss.manhattan > 0
    tr = Trainer(room, cfg, torch.device("cpu"))
    tr.initialise_shape()
    assert "box from" in tr.init_note
    cams = torch.tensor(room.normalization.to_normalized(room.camera_centers()), dtype=torch.float32)
    with torch.no_grad():
        assert bool((tr.fields.geometry.sdf(cams) > 0.03).all())
    sphere = Trainer(room, resolve_config("baseline", "cpu", 10), torch.device("cpu"))
    sphere.initialise_shape()  # the default init: nothing to do
    assert sphere.init_note == ""


def test_a_closed_room_renders_its_walls_colour_whatever_opacity_is_left_at_the_face():
    """render.indoor_far=last: the transmittance left at the region's face takes the last sample's colour, so a
    plain wall just inside the face renders as its photos whatever the opacity; black renders it darker."""
    from neudon_core.fields.fieldset import FieldSet
    from neudon_core.method.config import resolve_config
    from neudon_core.render.renderer import RenderState, render_rays
    from neudon_core.train.data import ray_bounds

    out = {}
    for far_colour in ("black", "last"):
        torch.manual_seed(0)
        cfg = resolve_config("baseline", "cpu", 10, [f"render.indoor_far={far_colour}"])
        fields = FieldSet(cfg, 1, "indoor", np.zeros((1, 3)))
        box = RoomBox(np.eye(3), np.full(3, -0.97), np.full(3, 0.97), (True,) * 6)  # walls 0.03 inside the face
        fit_to_box(fields.geometry, box, torch.device("cpu"), steps=60)
        last = fields.color.layers[-1].lin
        with torch.no_grad():  # one plain colour everywhere: sigmoid(0.5)
            last.weight.zero_()
            last.bias.fill_(0.5)
        d = torch.nn.functional.normalize(torch.randn(64, 3, generator=torch.Generator().manual_seed(1)), dim=-1)
        o = torch.zeros(64, 3)
        near, far = ray_bounds("indoor", o, d)
        st = RenderState(stage=1, density="neus", grad_mode="analytic", s_bound=0.05, training=False)
        with torch.no_grad():
            r = render_rays(fields, o, d, near, far, None, st, cfg, None)
        out[far_colour] = (r.rgb, r.acc)
    wall = torch.sigmoid(torch.tensor(0.5))
    rgb, acc = out["black"]
    assert float(acc.min()) < 0.95  # the scale leaves opacity at the face
    assert torch.allclose(rgb, acc[:, None] * wall, atol=1e-4)
    assert torch.allclose(out["last"][0], wall.expand(64, 3), atol=1e-4)


def test_the_run_header_names_a_preset_that_does_not_fit_the_scene():
    from neudon_core.method.config import resolve_config
    from neudon_core.train.trainer import run_hint

    man, base = resolve_config("manhattan", "cpu", 10), resolve_config("baseline", "cpu", 10)
    assert "--preset manhattan" in run_hint("indoor", base, priors=False)
    assert run_hint("indoor", base, priors=True) is None  # depth priors hold plain walls already
    assert run_hint("indoor", man, priors=False) is None
    assert "for rooms (this scene is object)" in run_hint("object", man, priors=False)
    assert run_hint("object", base, priors=False) is None
