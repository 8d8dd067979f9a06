"""Readers on tiny synthetic inputs made in the test: ScanNet++, Tanks and Temples, round trips, bad input."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from neudon_core.errors import InputError
from neudon_core.scene import Camera, Frame, Normalization, Scene
from neudon_core.scene.conventions import opencv_to_opengl
from neudon_core.scene.formats import ReaderOptions, export_colmap, export_transforms, read_scene
from neudon_core.scene.formats.tntlog import read_log, write_log
from helpers import look_at_c2w, ring_cameras, write_images

W, H, F = 48, 32, 40.0


def _tiny_scene(root, n=6) -> Scene:
    paths = write_images(root / "images", n, W, H)
    frames = [
        Frame(file=f"images/{p.name}", camera=Camera(W, H, F + i, F - i * 0.5, W / 2 + 0.3 * i, H / 2 - 0.1, c2w))
        for i, (p, c2w) in enumerate(zip(paths, ring_cameras(n)))
    ]
    s = Scene(root=root, frames=frames, normalization=Normalization(np.array([0.2, -0.1, 0.3]), 0.5))
    s.save()
    return s


def _same_cameras(a: Scene, b: Scene, tol=1e-6) -> None:
    assert len(a.frames) == len(b.frames)
    for fa, fb in zip(a.frames, b.frames):
        ca, cb = fa.camera, fb.camera
        assert (ca.width, ca.height) == (cb.width, cb.height)
        assert np.allclose([ca.fx, ca.fy, ca.cx, ca.cy], [cb.fx, cb.fy, cb.cx, cb.cy], atol=tol, rtol=0)
        assert np.abs(ca.c2w - cb.c2w).max() < tol


def test_round_trip_transforms_and_colmap(tmp_path):
    a = _tiny_scene(tmp_path / "a")
    with pytest.raises(InputError, match="must sit in the scene folder"):
        export_transforms(a, tmp_path / "export" / "transforms.json")
    js = export_transforms(a, tmp_path / "transforms.json")
    b = read_scene("transforms", js, tmp_path / "b", ReaderOptions(test_every=0))
    _same_cameras(a, b)
    assert [f.split for f in a.frames] == [f.split for f in b.frames]
    model = export_colmap(a, tmp_path / "model")
    c = read_scene("colmap", model, tmp_path / "c", ReaderOptions(images=a.root / "images", test_every=0))
    _same_cameras(a, c)
    # and the raw conventions: COLMAP stores w2c, transforms OpenGL c2w
    import pycolmap

    rec = pycolmap.Reconstruction(str(model))
    im = rec.images[1]
    w2c = np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]])
    assert np.abs(w2c @ a.frames[0].camera.c2w - np.eye(4)).max() < 1e-9
    d = json.loads(js.read_text())
    assert np.abs(np.array(d["frames"][0]["transform_matrix"]) - opencv_to_opengl(a.frames[0].camera.c2w)).max() < 1e-12


def _scannetpp(root, n=6, bad=(2,), test=(4,)):
    dslr = root / "dslr"
    imgs = write_images(dslr / "undistorted_images", n, W, H, ext=".JPG")
    (dslr / "undistorted_anon_masks").mkdir(parents=True)
    frames, tframes = [], []
    for i, (p, c2w) in enumerate(zip(imgs, ring_cameras(n, radius=1.0, height=0.0))):
        m = np.full((H, W), 255, np.uint8)
        m[:4, :4] = 0
        cv2.imwrite(str(dslr / "undistorted_anon_masks" / f"{p.stem}.png"), m)
        fr = {"file_path": p.name, "mask_path": f"{p.stem}.png", "transform_matrix": opencv_to_opengl(c2w).tolist(), "is_bad": i in bad}
        (tframes if i in test else frames).append(fr)
    js = {"camera_model": "PINHOLE", "fl_x": F, "fl_y": F, "cx": W / 2, "cy": H / 2, "w": W, "h": H, "frames": frames, "test_frames": tframes}
    (dslr / "nerfstudio").mkdir(parents=True)
    (dslr / "nerfstudio" / "transforms_undistorted.json").write_text(json.dumps(js))
    import trimesh

    (root / "scans").mkdir()
    box = trimesh.creation.box(extents=(3.0, 2.0, 1.5))
    box.apply_translation((0.2, -0.1, 0.3))
    box.export(root / "scans" / "mesh_aligned_0.05.ply")
    return imgs, box


def test_scannetpp_layout(tmp_path):
    imgs, box = _scannetpp(tmp_path / "room")
    s = read_scene("scannetpp", tmp_path / "room", tmp_path / "s")
    assert s.kind == "indoor" and s.gt_mesh is not None and s.gt_mesh_path().is_file()
    names = [f.file.split("/")[-1] for f in s.frames]
    assert imgs[2].name not in names and len(s.frames) == 5  # is_bad skipped
    assert [f.split for f in s.frames if f.file.endswith(imgs[4].name)] == ["test"]
    assert s.load_mask(0)[:4, :4].sum() == 0 and s.load_mask(0).mean() > 0.9
    v = s.normalization.to_normalized(box.vertices)
    assert np.abs(v).max() <= 1.0 and np.abs(v).max() > 0.8  # the room fills [-1, 1]^3
    assert np.allclose(s.frames[0].camera.c2w, ring_cameras(6, radius=1.0, height=0.0)[0], atol=1e-9)


def _tnt(root, n=5, log_n=None):
    import pycolmap

    imgs = write_images(root / "images", n, W, H)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[F, F, W / 2, H / 2], camera_id=1))
    poses = ring_cameras(n)
    for i, (p, c2w) in enumerate(zip(imgs, poses), start=1):
        rec.add_image_with_trivial_frame(pycolmap.Image(name=p.name, camera_id=1, image_id=i), pycolmap.Rigid3d(np.linalg.inv(c2w)[:3]))
    rng = np.random.default_rng(1)
    for x in rng.normal([0.2, -0.1, 0.3], 0.3, (50, 3)):
        rec.add_point3D(x, pycolmap.Track(), np.zeros(3, np.uint8))
    (root / "sparse" / "0").mkdir(parents=True)
    rec.write_binary(str(root / "sparse" / "0"))
    write_log(root / "Barn_COLMAP_SfM.log", poses[: log_n or n])
    return poses


def test_tnt_keeps_trajectories(tmp_path):
    poses = _tnt(tmp_path / "Barn")
    s = read_scene("tnt", tmp_path / "Barn", tmp_path / "s")
    assert s.kind == "outdoor" and s.source["tnt_scene"] == "Barn"
    traj = read_log(s.root / s.source["trajectory_log"])
    assert len(traj) == 5 and all(np.abs(a - b).max() < 1e-8 for a, b in zip(traj, poses))
    assert (s.root / s.source["colmap_sfm_log"]).is_file()
    # foreground (the point blob) inside the unit sphere, cameras outside
    assert np.linalg.norm(s.normalization.to_normalized(s.camera_centers()), axis=1).min() > 1.0


def test_tnt_log_count_mismatch(tmp_path):
    _tnt(tmp_path / "Barn", n=5, log_n=4)
    with pytest.raises(InputError, match="Barn_COLMAP_SfM.log: 4 poses"):
        read_scene("tnt", tmp_path / "Barn", tmp_path / "s")


def _transforms(root, n=4, sizes=None, missing=None):
    root.mkdir(parents=True)
    frames = []
    for i, c2w in enumerate(ring_cameras(n)):
        w, h = sizes[i] if sizes else (W, H)
        if i != missing:
            cv2.imwrite(str(root / f"{i}.png"), np.zeros((h, w, 3), np.uint8))
        frames.append({"file_path": f"{i}.png", "transform_matrix": opencv_to_opengl(c2w).tolist()})
    (root / "transforms.json").write_text(json.dumps({"fl_x": F, "w": W, "h": H, "frames": frames}))
    return root


def test_transforms_bad_input(tmp_path):
    with pytest.raises(InputError, match=r"2\.png: image referenced by transforms.json \(frame 2\) does not exist"):
        read_scene("transforms", _transforms(tmp_path / "a", missing=2), tmp_path / "o1")
    with pytest.raises(InputError, match=r"1\.png: image is 40x32 but 0\.png is 48x32"):
        read_scene("transforms", _transforms(tmp_path / "b", sizes=[(W, H), (40, H), (W, H), (W, H)]), tmp_path / "o2")
    with pytest.raises(InputError, match="only 2 frames"):
        read_scene("transforms", _transforms(tmp_path / "c", n=2), tmp_path / "o3")
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "transforms.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_scene("transforms", tmp_path / "d", tmp_path / "o4")
    assert not (tmp_path / "o1" / "scene.json").exists()
    ok = read_scene("transforms", _transforms(tmp_path / "e"), tmp_path / "o5")
    assert len(ok.frames) == 4


def test_transforms_distortion_matches_colmap_undistorter(tmp_path):
    """k1 k2 p1 p2: a point's distorted pixel maps, after undistortion, to its pinhole projection."""
    import pycolmap

    root = tmp_path / "d"
    root.mkdir()
    w, h, fx = 120, 90, 100.0
    dist = dict(k1=0.3, k2=-0.02, p1=0.002, p2=-0.001)
    cam = pycolmap.Camera(model="OPENCV", width=w, height=h, params=[fx, fx, 60.0, 45.0, *dist.values()])
    X = np.array([0.35, -0.25, 1.0])  # in camera coordinates, far enough out for distortion to matter
    uv_d = np.asarray(cam.img_from_cam(X)).ravel()
    ij = np.round(uv_d - 0.5).astype(int)  # the drawn blob is centred on this pixel, i.e. at ij + 0.5
    img = np.zeros((h, w, 3), np.uint8)
    cv2.circle(img, (int(ij[0]), int(ij[1])), 2, (255, 255, 255), -1)
    ray = np.asarray(cam.cam_from_img(ij + 0.5)).ravel()
    X = np.array([ray[0], ray[1], 1.0])  # the point the blob centre sees
    frames = []
    for i in range(3):
        cv2.imwrite(str(root / f"{i}.png"), img)
        c2w = look_at_c2w(np.array([0.5 * i, 0.2 * i, 0.0]), np.array([0.0, 0.0, 5.0]), up=(0.0, -1.0, 0.0))
        frames.append({"file_path": f"{i}.png", "transform_matrix": opencv_to_opengl(c2w).tolist()})
    (root / "transforms.json").write_text(json.dumps({"fl_x": fx, "cx": 60.0, "cy": 45.0, "w": w, "h": h, **dist, "frames": frames}))
    s = read_scene("transforms", root, tmp_path / "s")
    f = s.frames[0]
    uv, _ = f.camera.project(X[None])
    g = s.load_image(0)[..., 0]
    ys, xs = np.nonzero(g > 0.5)
    blob = np.array([xs.mean() + 0.5, ys.mean() + 0.5])
    assert np.linalg.norm(blob - uv[0]) < 0.3
    naive = ij + 0.5 - (np.array([60.0, 45.0]) - [f.camera.cx, f.camera.cy])  # blob left where it was drawn
    assert np.linalg.norm(uv[0] - naive) > 1.0  # ignoring the distortion would miss by more than a pixel
    assert (f.camera.width, f.camera.height) != (w, h) or not np.isclose(f.camera.cx, 60.0)


def test_user_region_of_interest(tmp_path, monkeypatch, capsys):
    from helpers import run_cli

    js = _transforms(tmp_path / "a")
    est = read_scene("transforms", js, tmp_path / "est")
    code, err = run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s", "--center", "0.5,-1,2", "--radius", "4"],
                        monkeypatch, capsys)
    assert code == 0, err
    s = Scene.load(tmp_path / "s")
    assert np.allclose(s.normalization.center, [0.5, -1, 2]) and s.normalization.scale == pytest.approx(0.25)
    assert "user" in s.source["region_of_interest"]
    code, err = run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "r", "--radius", "3"], monkeypatch, capsys)
    r = Scene.load(tmp_path / "r")  # only the radius: the estimated centre stays
    assert code == 0 and np.allclose(r.normalization.center, est.normalization.center) and r.normalization.scale == pytest.approx(1 / 3)
    for bad in (["--center", "1,2"], ["--radius", "-1"], ["--center", "1,nan,2"]):
        code, err = run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "x", *bad], monkeypatch, capsys)
        assert code == 2 and ("--center" in err or "--radius" in err), err


def test_user_region_of_interest_as_a_box(tmp_path, monkeypatch, capsys):
    from helpers import run_cli

    js = _transforms(tmp_path / "a")
    code, err = run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s", "--kind", "object",
                         "--bbox", "-1,-2,0,1,2,4"], monkeypatch, capsys)
    assert code == 0, err
    s = Scene.load(tmp_path / "s")  # centre (0, 0, 2); the sphere around the box: radius = half its diagonal
    assert np.allclose(s.normalization.center, [0, 0, 2]) and s.normalization.scale == pytest.approx(1 / 3)
    for bad in (["--bbox", "0,0,0,1,1"], ["--bbox", "0,0,0,1,-1,1"], ["--bbox", "0,0,0,1,1,1", "--radius", "2"]):
        code, err = run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "x", *bad], monkeypatch, capsys)
        assert code == 2 and "--bbox" in err and len(err.strip().splitlines()) == 1, err
