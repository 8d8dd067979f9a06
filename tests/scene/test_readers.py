"""Readers on the real samples in ../shared/data, checked by projecting known 3-D points."""

from __future__ import annotations

import json

import numpy as np

from helpers import shared_data, write_dtu_scan
from neudon_core.scene import Scene
from neudon_core.scene.conventions import opengl_to_opencv
from neudon_core.scene.formats import ReaderOptions, read_scene


def _in_mask(scene: Scene, point_world: np.ndarray) -> list[bool]:
    hits = []
    for i, f in enumerate(scene.frames):
        uv, z = f.camera.project(point_world[None])
        m = scene.load_mask(i)
        u, v = uv[0]
        inside = z[0] > 0 and 0 <= u < m.shape[1] and 0 <= v < m.shape[0]
        hits.append(bool(inside and m[int(v), int(u)]))
    return hits


def test_dtu_sphere_centre_projects_into_every_mask(tmp_path):
    src = shared_data("dtu_scan24")
    scene = read_scene("dtu", src, tmp_path / "s")
    assert len(scene.frames) == 49 and scene.kind == "object"
    npz = np.load(src / "cameras_sphere.npz")
    S = npz["scale_mat_0"]
    assert np.allclose(scene.normalization.to_world(np.zeros(3)), S[:3, 3])
    assert np.isclose(1.0 / scene.normalization.scale, S[0, 0])
    centre = scene.normalization.to_world(np.zeros((1, 3)))[0]
    assert all(_in_mask(scene, centre))
    # The decomposition reproduces world_mat exactly (up to scale and the +0.5 pixel-centre shift).
    f = scene.frames[3]
    X = np.array([[S[0, 3] + 10.0, S[1, 3] - 5.0, S[2, 3] + 3.0]])
    uv, _ = f.camera.project(X)
    p = npz["world_mat_3"][:3] @ np.append(X[0], 1.0)
    assert np.allclose(uv[0], p[:2] / p[2] + 0.5, atol=1e-6)
    # A point far outside the unit sphere lands outside most masks: the check can fail.
    far = scene.normalization.to_world(np.array([[0.0, 0.0, 3.0]]))[0]
    assert sum(_in_mask(scene, far)) < 25
    assert Scene.load(tmp_path / "s").frames[0].mask is not None


def test_figurine_colmap_points_reproject_below_one_pixel(tmp_path):
    src = shared_data("figurine_colmap")
    scene = read_scene("colmap", src, tmp_path / "s")
    assert len(scene.frames) == 23 and scene.source["num_points"] == 1443
    from neudon_core.scene.formats.colmap import load_reconstruction

    rec = load_reconstruction(src / "sparse")
    by_name = {f.file.split("/", 1)[1]: f for f in scene.frames}
    errs = []
    for p in rec.points3D.values():
        for el in p.track.elements:
            im = rec.images[el.image_id]
            uv, z = by_name[im.name].camera.project(p.xyz[None])
            assert z[0] > 0
            errs.append(np.linalg.norm(uv[0] - im.points2D[el.point2D_idx].xy))
    errs = np.asarray(errs)
    assert len(errs) == 5931
    assert errs.mean() < 1.0 and np.percentile(errs, 95) < 1.0
    # Per-image sizes differ in this sample: each frame keeps its own.
    assert len({(f.camera.width, f.camera.height) for f in scene.frames}) > 1
    assert (scene.root / "sparse" / "points3D.bin").is_file()


def test_lego_blender_alpha_becomes_mask(tmp_path):
    src = shared_data("lego_train")
    scene = read_scene("blender", src, tmp_path / "s", ReaderOptions(test_every=8))
    assert len(scene.frames) == 100 and scene.source["reader"] == "blender"
    assert scene.split_indices("test") == list(range(0, 100, 8))
    c = scene.frames[0].camera
    d = json.loads((src / "transforms_train.json").read_text())
    assert np.isclose(c.fx, 0.5 * 400 / np.tan(0.5 * d["camera_angle_x"]))
    assert np.allclose(c.c2w, opengl_to_opencv(np.array(d["frames"][0]["transform_matrix"])), atol=1e-6)
    m = scene.load_mask(0)
    assert 0.05 < m.mean() < 0.6
    img = scene.load_image(0)
    assert np.mean(np.all(img[~m] > 0.98, axis=-1)) > 0.97  # composited on white (soft edges aside)
    assert all(_in_mask(scene, np.zeros(3)))  # the object sits at the origin
    assert sum(_in_mask(scene, np.array([0.0, 0.0, 3.5]))) < 20  # a point well off the object mostly misses
    r = 1.0 / scene.normalization.scale
    assert 1.0 < r < 2.0 and np.linalg.norm(scene.normalization.center) < 0.1


def test_fox_transforms_undistorted(tmp_path):
    src = shared_data("fox")
    scene = read_scene("transforms", src, tmp_path / "s")
    d = json.loads((src / "transforms.json").read_text())
    assert len(scene.frames) == 67 and scene.source.get("undistorted")
    c = scene.frames[0].camera
    # k1 > 0 barrel-free (pincushion-ish) lens: COLMAP's undistorter trims the border.
    assert (c.width, c.height) != (1080, 1920) and abs(c.width - 1080) < 60 and abs(c.height - 1920) < 60
    assert np.isclose(c.fx, d["fl_x"]) and np.isclose(c.fy, d["fl_y"])
    assert scene.load_image(0).shape == (c.height, c.width, 3)
    centres = np.array([np.array(f["transform_matrix"])[:3, 3] for f in d["frames"]])
    assert np.allclose(scene.camera_centers(), centres, atol=1e-9)
    # Every camera looks toward the normalisation centre (the fox), which lies inside each view.
    ctr = scene.normalization.center
    for f in scene.frames:
        uv, z = f.camera.project(ctr[None])
        assert z[0] > 0 and 0 <= uv[0, 0] < f.camera.width and 0 <= uv[0, 1] < f.camera.height


def test_dtu_says_its_region_comes_from_the_scale_mat(tmp_path):
    """prepare's summary reads source["region_of_interest"]; without it a DTU scene claimed its sphere was
    fitted where the optical axes meet."""
    scene = read_scene("dtu", write_dtu_scan(tmp_path / "scan"), tmp_path / "s")
    assert "scale_mat_0" in Scene.load(tmp_path / "s").source["region_of_interest"]
    user = read_scene("dtu", write_dtu_scan(tmp_path / "scan2"), tmp_path / "u", ReaderOptions(radius=2.0))
    assert user.source["region_of_interest"] == "set by the user (--center / --radius)"
    assert scene.normalization.scale != user.normalization.scale
