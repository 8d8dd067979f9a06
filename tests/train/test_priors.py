"""Depth priors (issue 17, MonoSDF row): the losses, the readers keeping depth maps, the fit plumbing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from neudon_core.errors import ConfigError
from neudon_core.train import losses as L
from neudon_core.method.config import prior_overrides, resolve_config, used_priors


def test_scale_shift_invariant_loss_is_zero_for_an_affine_copy_per_image():
    g = torch.Generator().manual_seed(0)
    truth = torch.rand(300, generator=g) * 3 + 0.5
    ids = torch.arange(300) % 3
    a, b = torch.tensor([2.0, 0.5, 7.0]), torch.tensor([0.3, -1.0, 4.0])
    depth = a[ids] * truth + b[ids]  # another affine map in each image
    assert float(L.depth_prior(truth, depth, ids, 3)) < 1e-6
    assert float(L.depth_prior(truth, depth, ids, 3, target_scale=50.0)) < 1e-4  # MonoSDF's target scaling
    assert float(L.depth_prior(truth, depth, ids, 3, align="none")) > 1.0  # metric comparison sees the difference
    noisy = depth + 0.1 * torch.randn(300, generator=g)
    assert float(L.depth_prior(truth, noisy, ids, 3)) > 1e-3  # the loss is not zero for anything


def test_scale_shift_fit_recovers_the_map_and_keeps_identity_for_tiny_groups():
    x = torch.linspace(0, 1, 50)
    ids = torch.zeros(50, dtype=torch.long)
    ids[-1] = 1  # a group with one ray cannot be fitted
    a, b = L.scale_shift(x, 3 * x - 2, ids, 2)
    assert torch.allclose(a[:-1], torch.full((49,), 3.0), atol=1e-4) and torch.allclose(b[:-1], torch.full((49,), -2.0), atol=1e-4)
    assert float(a[-1]) == 1.0 and float(b[-1]) == 0.0


def test_depth_prior_gradient_moves_prediction_towards_shape_of_truth():
    truth = torch.linspace(1, 2, 64)
    pred = (truth + 0.2 * torch.sin(truth * 20)).requires_grad_(True)
    L.depth_prior(pred, 5 * truth + 1).backward()
    with torch.no_grad():
        step = pred - 0.5 * pred.grad / pred.grad.abs().max()
    assert float(L.depth_prior(step, 5 * truth + 1)) < float(L.depth_prior(pred.detach(), 5 * truth + 1))


def test_normal_prior_is_zero_for_equal_directions_and_positive_otherwise():
    n = torch.nn.functional.normalize(torch.randn(10, 3), dim=-1)
    assert float(L.normal_prior(2 * n, n)) < 1e-6
    assert float(L.normal_prior(-n, n)) > 3.0


def test_priors_option_and_preset():
    assert prior_overrides("depth") == ["loss.depth=0.1", "train.batch_images=8", "loss.depth_target_scale=50.0"]
    with pytest.raises(ConfigError):
        prior_overrides("lidar")
    cfg = resolve_config("neudonatello", "cpu", overrides=prior_overrides("depth"))
    assert used_priors(cfg) == ("depth",)
    assert used_priors(resolve_config("neudonatello", "cpu")) == ()
    m = resolve_config("monosdf", "cpu")
    assert used_priors(m) == ("depth",) and m.loss.eikonal == 0.1 and not m.model.uncertainty
    assert m.loss.depth_target_scale == 50.0


def _scene_with_depth(tmp_path, distorted: bool = False, depth_size=None):
    import cv2

    src = tmp_path / "src"
    (src / "images").mkdir(parents=True)
    (src / "depth").mkdir()
    frames = []
    for i in range(4):
        img = np.full((24, 32, 3), 40 * i, np.uint8)
        cv2.imwrite(str(src / "images" / f"{i}.png"), img)
        w, h = depth_size or (32, 24)
        dep = np.full((h, w), 1000 + 100 * i, np.uint16)
        dep[0, 0] = 0  # no value
        cv2.imwrite(str(src / "depth" / f"{i}.png"), dep)
        c2w = np.eye(4)
        c2w[0, 3] = 0.1 * i
        frames.append({"file_path": f"images/{i}.png", "depth_file_path": f"depth/{i}.png", "transform_matrix": c2w.tolist()})
    js = {"fl_x": 30.0, "fl_y": 30.0, "cx": 16.0, "cy": 12.0, "w": 32, "h": 24, "depth_unit_scale_factor": 0.001,
          "frames": frames}
    if distorted:
        js["k1"] = 0.05
    (src / "transforms.json").write_text(json.dumps(js))
    return src


def test_transforms_reader_keeps_depth_in_world_units(tmp_path):
    from neudon_core.scene.model import Scene
    from neudon_core.scene.formats import ReaderOptions, read_scene

    src = _scene_with_depth(tmp_path)
    sc = read_scene("transforms", src / "transforms.json", tmp_path / "scene", ReaderOptions(kind="object"))
    sc = Scene.load(sc.root)
    assert sc.has_depth("train") and sc.has_depth("test")
    d = sc.load_depth(2)
    assert d.shape == (24, 32) and d[0, 0] == 0 and np.allclose(d[5, 5], 1.2)
    half = sc.downscaled(2).load_depth(2)
    assert half.shape == (12, 16) and np.allclose(half[3, 3], 1.2) and half[0, 0] > 0  # median of the valid ones


def test_lidar_sized_depth_is_brought_to_the_image_size_and_undistorted(tmp_path):
    from neudon_core.scene.formats import ReaderOptions, read_scene

    src = _scene_with_depth(tmp_path, distorted=True, depth_size=(16, 12))
    sc = read_scene("transforms", src / "transforms.json", tmp_path / "scene", ReaderOptions(kind="object"))
    c = sc.frames[1].camera
    d = sc.load_depth(1)
    assert d.shape == (c.height, c.width)
    assert np.isclose(np.median(d[d > 0]), 1.1)


def test_depth_of_another_aspect_ratio_is_one_line(tmp_path):
    from neudon_core.errors import InputError
    from neudon_core.scene.formats import ReaderOptions, read_scene

    src = _scene_with_depth(tmp_path, depth_size=(20, 20))
    with pytest.raises(InputError, match="aspect ratio"):
        read_scene("transforms", src / "transforms.json", tmp_path / "scene", ReaderOptions(kind="object"))


def test_depth_priors_without_depth_maps_is_one_line(tmp_path):
    from neudon_core.scene.model import Scene
    from neudon_core.scene.formats import ReaderOptions, read_scene
    from neudon_core.train.trainer import check_priors

    src = _scene_with_depth(tmp_path)
    js = json.loads((src / "transforms.json").read_text())
    for f in js["frames"]:
        del f["depth_file_path"]
    (src / "transforms.json").write_text(json.dumps(js))
    sc = read_scene("transforms", src / "transforms.json", tmp_path / "scene", ReaderOptions(kind="object"))
    with pytest.raises(ConfigError, match="depth map"):
        check_priors(resolve_config("monosdf", "cpu"), Scene.load(sc.root))


def test_synthetic_scene_writes_exact_z_depth(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene

    sc = generate_scene(tmp_path / "s", "object", n_views=2, width=24, height=24, spp=1, progress=False)
    c = sc.frames[0].camera
    d = sc.load_depth(0)
    m = sc.load_mask(0)
    assert d.shape == (24, 24) and (d[~m] == 0).all() and (d[m] > 0).all()
    # the hit point of the centre pixel, back along the optical axis, lies on the GT mesh
    import trimesh

    mesh = trimesh.load(sc.gt_mesh_path(), process=False)
    v, u = 12, 12
    z = float(d[v, u])
    x_cam = np.array([(u + 0.5 - c.cx) / c.fx * z, (v + 0.5 - c.cy) / c.fy * z, z])
    x = c.c2w[:3, :3] @ x_cam + c.c2w[:3, 3]
    import open3d as o3d

    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    dist = rs.compute_distance(o3d.core.Tensor(x[None].astype(np.float32))).numpy()
    assert dist[0] < 1e-3 * np.linalg.norm(mesh.extents)


def test_fit_with_depth_priors_runs_and_logs_the_term(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.train import fit

    generate_scene(tmp_path / "s", "object", n_views=6, width=32, height=32, spp=1, progress=False)
    cfg = resolve_config("neudonatello", "cpu", iters=4, overrides=[*prior_overrides("depth"), "train.eval_views=0",
                                                                    "train.rays=128"])
    r = fit(tmp_path / "s", tmp_path / "run", cfg, show_progress=False)
    assert r.status == "done"
    logs = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert any("depth" in rec for rec in logs)
    assert json.loads((tmp_path / "run" / "run.json").read_text())["priors"] == ["depth"]


def test_cached_bench_entries_survive_a_new_config_key_at_its_default():
    from neudon_core.bench.signature import same_signature, same_train_config

    new = resolve_config("baseline", "cpu").to_dict()
    old = json.loads(json.dumps(new))
    del old["loss"]["depth"]  # made before the key existed: it ran with no depth term
    assert same_train_config(old, new)
    assert same_signature({"res": 384, "config": old}, {"res": 384, "config": new}, "config")
    assert not same_signature({"res": 256, "config": old}, {"res": 384, "config": new}, "config")
    prior = resolve_config("baseline", "cpu", overrides=["loss.depth=0.1"]).to_dict()
    assert not same_train_config(old, prior)  # the key is on now: the old entry did not have it
    old["loss"]["rgb"] = 2.0
    assert not same_train_config(old, new)
    # a default that changed later: an entry without the key ran with the old value, so it does not match now
    legacy = json.loads(json.dumps(new))
    del legacy["loss"]["backdrop"]
    assert new["loss"]["backdrop"] == 0.1 and not same_train_config(legacy, new)
    assert same_train_config(legacy, resolve_config("baseline", "cpu", overrides=["loss.backdrop=0"]).to_dict())


def test_depth_at_the_zero_crossing_is_unbiased_where_the_rendered_mean_is_not():
    """A plane at t = 1 under a VolSDF density of scale 0.05: the weights' mean lies about a third of a scale
    behind it (most opacity builds up inside the solid), so a depth prior on the mean places the zero level
    off the truth by as much; the crossing is the plane itself."""
    import torch

    from neudon_core.train.multiview import surface_crossing

    t = torch.linspace(0.0, 2.0, 65)[None]
    f = 1.0 - t
    beta = 0.05
    cdf = torch.where(-f <= 0, 0.5 * torch.exp(-f / beta), 1 - 0.5 * torch.exp(f / beta))  # Laplace CDF of -f
    sigma = cdf / beta
    alpha = 1 - torch.exp(-sigma[:, :-1] * (t[:, 1:] - t[:, :-1]))
    trans = torch.cumprod(torch.cat([torch.ones(1, 1), 1 - alpha[:, :-1]], 1), 1)
    w = trans * alpha
    mean = float((w * t[:, :-1]).sum() / w.sum())
    cross, has = surface_crossing(f, t)
    assert bool(has[0]) and abs(float(cross[0]) - 1.0) < 1e-4
    assert 1.01 < mean < 1.03  # the bias the crossing removes: 0.35 x the density scale


def test_fit_with_depth_at_the_crossing_logs_the_term(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.train import fit

    generate_scene(tmp_path / "s", "object", n_views=6, width=32, height=32, spp=1, progress=False)
    cfg = resolve_config("monosdf", "cpu", iters=4, overrides=["loss.depth_at=crossing", "train.eval_views=0",
                                                               "train.rays=128"])
    fit(tmp_path / "s", tmp_path / "run", cfg, show_progress=False)
    logs = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert any(np.isfinite(rec.get("depth", np.nan)) for rec in logs)
    with pytest.raises(ConfigError):
        resolve_config("monosdf", "cpu", overrides=["loss.depth_at=median"])


def test_normals_from_depth_recover_a_tilted_plane_and_skip_edges():
    from neudon_core.scene.depth_normals import normals_from_depth

    fx = fy = 40.0
    cx, cy, h, w = 16.0, 12.0, 24, 32
    n_true = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])  # faces the camera (n . p < 0)
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    ray = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], -1)
    z = -2.0 / (ray @ n_true)  # the plane n . X = -2: depth along each ray, z-component of X = z * ray
    z[:, 20:] *= 1.5  # a second surface behind an occlusion edge
    z[5, 5] = 0.0  # a pixel without depth
    n = normals_from_depth(z, fx, fy, cx, cy)
    good = np.abs(n).sum(-1) > 0
    assert np.allclose(n[2:-2, 2:18][good[2:-2, 2:18]], n_true, atol=1e-6)
    assert not good[0].any() and not good[:, 19:21].any()  # borders and the occlusion edge
    assert not good[5, 4:7].any() and not good[4:7, 5].any()  # the pixel without depth and its 4 neighbours
    assert good.mean() > 0.7


def test_normals_from_the_room_depth_match_its_walls(tmp_path):
    """The built-in room's exact depth: the world normal at the centre pixel of each view is the GT face's."""
    import open3d as o3d
    import trimesh

    from neudon_core.scene.depth_normals import normals_from_depth
    from neudon_core.synthetic.scenes import generate_scene

    sc = generate_scene(tmp_path / "s", "room", n_views=4, width=48, height=36, spp=1, progress=False)
    mesh = trimesh.load(sc.gt_mesh_path(), process=False)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)), o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    checked = 0
    for i, f in enumerate(sc.frames):
        c = f.camera
        n = normals_from_depth(sc.load_depth(i), c.fx, c.fy, c.cx, c.cy)[18, 24]
        if not np.abs(n).sum():
            continue  # an edge at the centre pixel
        o, d = c.c2w[:3, 3], c.c2w[:3, :3] @ np.array([(24.5 - c.cx) / c.fx, (18.5 - c.cy) / c.fy, 1.0])
        hit = rs.cast_rays(o3d.core.Tensor(np.r_[o, d / np.linalg.norm(d)][None].astype(np.float32)))
        face_n = np.asarray(mesh.face_normals[int(hit["primitive_ids"].numpy()[0])])
        assert abs(float((c.c2w[:3, :3] @ n) @ face_n)) > 0.99
        checked += 1
    assert checked >= 2


def test_fit_with_depth_and_normal_priors_logs_both(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.train import fit

    generate_scene(tmp_path / "s", "object", n_views=6, width=32, height=32, spp=1, progress=False)
    cfg = resolve_config("baseline", "cpu", iters=4, overrides=[*prior_overrides("depth,normal"), "train.eval_views=0",
                                                                "train.rays=128"])
    assert used_priors(cfg) == ("depth", "normal")
    r = fit(tmp_path / "s", tmp_path / "run", cfg, show_progress=False)
    assert r.status == "done"
    logs = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert any("normal" in rec and np.isfinite(rec["normal"]) for rec in logs)
    assert json.loads((tmp_path / "run" / "run.json").read_text())["priors"] == ["depth", "normal"]
