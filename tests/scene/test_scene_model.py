"""Scene model: save / load round trip, validation errors that name the file, convention round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest

from neudon_core.errors import InputError
from neudon_core.scene import Camera, Frame, Normalization, Scene
from neudon_core.scene.conventions import c2w_to_w2c, opencv_to_opengl, opengl_to_opencv, w2c_to_c2w
from neudon_core.scene.normalize import compute_normalization, rays_focus
from helpers import ring_cameras, write_images


def _scene(root, n=4) -> Scene:
    paths = write_images(root / "images", n)
    frames = [Frame(f"images/{p.name}", Camera(48, 32, 40.0, 41.0, 24.0, 16.0, c)) for p, c in zip(paths, ring_cameras(n))]
    return Scene(root=root, frames=frames, normalization=Normalization(np.array([1.0, 2.0, 3.0]), 0.25))


def test_save_load_round_trip(tmp_path):
    s = _scene(tmp_path / "s")
    s.frames[1].split = "test"
    s.save()
    t = Scene.load(tmp_path / "s")
    assert [f.split for f in t.frames] == ["train", "test", "train", "train"]
    for a, b in zip(s.frames, t.frames):
        assert np.array_equal(a.camera.c2w, b.camera.c2w) and a.camera.fx == b.camera.fx
    x = np.array([[0.3, -0.2, 5.0]])
    assert np.allclose(t.normalization.to_world(t.normalization.to_normalized(x)), x, atol=1e-12)


def test_validation_names_file_and_problem(tmp_path):
    s = _scene(tmp_path / "s")
    s.save()
    d = json.loads(s.path.read_text())
    d["frames"][2]["c2w"][0][0] = 3.0
    s.path.write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"frame 2 .*not orthonormal"):
        Scene.load(tmp_path / "s")
    s.save()
    (tmp_path / "s" / s.frames[0].file).unlink()
    with pytest.raises(InputError, match=r"img_000.png: image file is missing"):
        Scene.load(tmp_path / "s")
    with pytest.raises(InputError, match="no scene.json"):
        Scene.load(tmp_path)


def test_convention_round_trips_are_identity():
    rng = np.random.default_rng(0)
    for c2w in ring_cameras(5, seed=2):
        c2w[:3, 3] += rng.normal(size=3)
        assert np.abs(opengl_to_opencv(opencv_to_opengl(c2w)) - c2w).max() < 1e-12
        assert np.abs(w2c_to_c2w(c2w_to_w2c(c2w)) - c2w).max() < 1e-12
        # OpenGL camera looks along -z: the OpenCV +z axis is the GL -z axis
        assert np.allclose(opencv_to_opengl(c2w)[:3, 2], -c2w[:3, 2])


def test_normalization_object_and_indoor():
    cams = [Camera(48, 32, 40.0, 40.0, 24.0, 16.0, c) for c in ring_cameras(8, target=(0.2, -0.1, 0.3))]
    o = np.stack([c.center for c in cams])
    d = np.stack([c.c2w[:3, 2] for c in cams])
    assert np.allclose(rays_focus(o, d), [0.2, -0.1, 0.3], atol=1e-5)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (500, 3)) + [0.2, -0.1, 0.3]
    n = compute_normalization("object", cams, pts)
    r = np.linalg.norm(n.to_normalized(pts), axis=1)
    assert np.percentile(r, 90) < 1.0 and r.max() > 0.6  # object fills the sphere, mostly inside
    n = compute_normalization("indoor", cams, pts * 10)
    assert np.abs(n.to_normalized(np.vstack([pts * 10, o]))).max() <= 1.0
    with pytest.raises(InputError, match="unknown scene kind"):
        compute_normalization("cave", cams, pts)


def test_object_normalization_keeps_cameras_outside_a_one_sided_capture():
    """A forward-facing capture of a wall-mounted object (fox): the axes meet at the wall, the sparse points
    run from the wall to the cameras; the sphere must hold the object and stay clear of every camera."""
    from neudon_core.synthetic.scenes import look_at

    rng = np.random.default_rng(1)
    cams = []
    for k in range(12):  # an arc of cameras 3 units in front of a wall at y = 0, looking at the wall
        a = np.radians(-40 + 80 * k / 11)
        eye = np.array([3 * np.sin(a), -3 * np.cos(a), 0.3 * np.sin(3 * a)])
        cams.append(Camera(64, 64, 60.0, 60.0, 32.0, 32.0, look_at(eye, np.array([0.0, 0.0, 0.0]))))
    wall = np.c_[rng.uniform(-4, 4, 3000), rng.uniform(0, 0.05, 3000), rng.uniform(-4, 4, 3000)]
    obj = rng.normal(0, 0.25, (800, 3)) + [0.0, -0.5, 0.0]  # the object, in front of the wall
    stray = np.c_[rng.uniform(-3, 3, 200), rng.uniform(-2.9, -1.5, 200), rng.uniform(-2, 2, 200)]  # near the cameras
    n = compute_normalization("object", cams, np.vstack([wall, obj, stray]))
    cam_r = np.linalg.norm(n.to_normalized(np.stack([c.center for c in cams])), axis=1)
    assert cam_r.min() >= 1.2  # every camera well outside the unit sphere
    obj_r = np.linalg.norm(n.to_normalized(obj), axis=1)
    assert np.percentile(obj_r, 90) < 1.0  # the object is inside
