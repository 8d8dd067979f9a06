"""ScanNet++ protocol: frustum + occlusion culling from the scene's cameras, then metrics at 0.025."""

from __future__ import annotations

import numpy as np
import pytest

from neudon_core.errors import InputError
from neudon_core.evaluate.metrics import evaluate_surfaces
from neudon_core.evaluate.scannetpp import ScannetppConfig, evaluate_scannetpp, visible_mask
from neudon_core.evaluate.surfaces import Surface
from neudon_core.scene.model import Camera


def rect(x0, x1, y0, y1, z, n=8) -> Surface:
    xs, ys = np.meshgrid(np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1), indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return Surface(v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]))


def union(*s: Surface) -> Surface:
    off = np.cumsum([0] + [len(x.vertices) for x in s[:-1]])
    return Surface(np.concatenate([x.vertices for x in s]), np.concatenate([x.faces + o for x, o in zip(s, off)]))


def down_camera(center=(1.0, 1.0, 2.0)) -> Camera:
    """Looks straight down; fx = 400 on a 200 px image sees [0.5, 1.5]^2 of the plane z = 0."""
    c2w = np.eye(4)
    c2w[:3, :3] = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    c2w[:3, 3] = center
    return Camera(200, 200, 400.0, 400.0, 100.0, 100.0, c2w)


PLANE = rect(0, 2, 0, 2, 0.0, n=16)
OCCLUDER = rect(0.6, 0.9, 0.6, 0.9, 0.5, n=2)  # its shadow on the plane is [0.467, 0.867]^2


def test_visibility_frustum_and_occlusion():
    scene = union(PLANE, OCCLUDER)
    pts = np.array([[1.2, 1.2, 0.0], [0.7, 0.7, 0.0], [1.8, 1.8, 0.0], [0.7, 0.7, 0.5], [1.2, 1.2, -0.3]])
    seen = visible_mask(pts, scene, [down_camera()], ScannetppConfig(depth_tol=0.05))
    assert seen.tolist() == [True, False, False, True, False]
    # A second camera over the hidden spot sees it: one camera is enough.
    seen2 = visible_mask(pts, scene, [down_camera(), down_camera((0.7, 0.7, 0.4))], ScannetppConfig())
    assert seen2[1] and not seen2[2]


def test_culling_ignores_what_no_camera_sees():
    gt = union(PLANE, OCCLUDER)
    pred = union(rect(0.5, 1.5, 0.5, 1.5, 0.0, n=8), OCCLUDER)  # only what the camera could see
    cams = [down_camera()]
    plain = evaluate_surfaces(pred, gt, threshold=0.025, n_points=40_000, warn_frames=False)
    m = evaluate_scannetpp(pred, gt, cams, ScannetppConfig(n_points=40_000))
    assert plain.recall < 0.4
    assert m.recall > 0.97 and m.precision > 0.97
    assert m.threshold == 0.025 and m.info["protocol"] == "scannetpp"
    assert 0 < m.info["kept_gt"] < 0.3


def test_no_camera_sees_the_mesh():
    far = Surface(PLANE.vertices + np.array([100.0, 0, 0]), PLANE.faces)
    with pytest.raises(InputError, match="different frames"):
        evaluate_scannetpp(far, PLANE, [down_camera()], ScannetppConfig(n_points=2000))
    with pytest.raises(InputError, match="triangle mesh"):
        visible_mask(PLANE.vertices, Surface(PLANE.vertices), [down_camera()])
