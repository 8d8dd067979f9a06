"""The built-in synthetic scenes: images reproduce from the stored GT mesh + cameras, the mesh is
watertight, the geometry sits where the normalisation says, and the camera conventions agree with
the scene model."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from neudon_core.errors import ConfigError, InputError
from neudon_core.scene.model import Scene
from neudon_core.synthetic.scenes import (
    DEFAULTS,
    generate_scene,
    object_cameras_normalized,
    render_views,
)
from neudon_core.synthetic.geometry import (
    OBJECT_PARTS,
    ROOM_HI,
    ROOM_LO,
    object_albedo,
    object_mesh,
    room_air_sdf,
)
from neudon_core.synthetic.render import MeshRenderer, ShaderSpec, pixel_rays

TOL = 1.0 / 255.0 + 1e-6


@pytest.fixture(scope="module")
def object_scene(tmp_path_factory) -> Scene:
    # non-square on purpose: a width/height swap anywhere would show up
    return generate_scene(
        tmp_path_factory.mktemp("obj") / "scene", "object", n_views=10, width=56, height=48, mesh_resolution=96,
        progress=False,
    )


@pytest.fixture(scope="module")
def room_scene(tmp_path_factory) -> Scene:
    return generate_scene(tmp_path_factory.mktemp("room") / "scene", "room", n_views=10, width=48, height=36,
                          progress=False)


def _assert_rerender_matches(scene: Scene, kind: str) -> None:
    loaded = Scene.load(scene.root)  # everything from disk: scene.json + gt_mesh.ply
    mesh = trimesh.load(loaded.gt_mesh_path(), force="mesh")  # trimesh's own loader, default processing
    renders = render_views(mesh, [f.camera for f in loaded.frames], kind=kind, with_alpha=True)
    assert len(renders) == len(loaded.frames)
    for i, r in enumerate(renders):
        stored = loaded.load_image(i)
        assert stored.shape == r[..., :3].shape
        err = np.abs(stored - r[..., :3]).max()
        assert err < TOL, f"view {i}: max abs error {err * 255:.2f}/255"
        if kind == "room":
            assert r[..., 3].min() == 1.0  # closed room: every ray hits
        if kind == "object":
            from neudon_core.scene.images import read_rgb

            stored_alpha = read_rgb(loaded.mask_path(i))[..., 0]
            assert np.abs(stored_alpha - r[..., 3]).max() < TOL
            assert loaded.load_mask(i).sum() > 0.05 * r[..., 3].size  # the object is really in view


def test_object_images_reproduce_from_gt_mesh(object_scene):
    _assert_rerender_matches(object_scene, "object")


def test_room_images_reproduce_from_gt_mesh(room_scene):
    _assert_rerender_matches(room_scene, "room")


def test_render_views_from_scene_uses_stored_settings(object_scene):
    imgs = render_views(object_scene, object_scene.frames[:2])
    for i, img in enumerate(imgs):
        assert np.abs(object_scene.load_image(i) - img).max() < TOL


def test_object_gt_mesh_watertight_and_inside_unit_sphere(object_scene):
    mesh = trimesh.load(object_scene.gt_mesh_path(), force="mesh")
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward normals
    xn = object_scene.normalization.to_normalized(mesh.vertices)
    r = np.linalg.norm(xn, axis=1)
    assert r.max() <= 0.9  # ~10 % margin to the unit sphere
    assert r.max() > 0.6  # and it is not a speck
    # world frame is not the normalised frame: the world mesh is off-centre and scaled
    assert np.linalg.norm(mesh.vertices.mean(0) - xn.mean(0)) > 0.5
    assert np.ptp(mesh.vertices, axis=0).max() > 1.5 * np.ptp(xn, axis=0).max()


def test_default_resolution_object_mesh_is_watertight():
    mesh = object_mesh()  # the resolution generate_scene uses by default
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert np.linalg.norm(mesh.vertices, axis=1).max() <= 0.9


def test_room_fits_box_with_cameras_inside(room_scene):
    assert room_scene.kind == "indoor"
    assert all(f.mask is None for f in room_scene.frames)
    mesh = trimesh.load(room_scene.gt_mesh_path(), force="mesh")
    assert mesh.is_watertight and mesh.is_winding_consistent
    xn = room_scene.normalization.to_normalized(mesh.vertices)
    assert np.abs(xn).max() <= 1.0
    assert np.allclose(xn.min(0), ROOM_LO, atol=1e-5) and np.allclose(xn.max(0), ROOM_HI, atol=1e-5)
    cams = room_scene.normalization.to_normalized(room_scene.camera_centers())
    assert np.all(np.abs(cams) < 1.0)
    assert np.all(room_air_sdf(cams) > 0.1)  # inside the room's free space, clear of the furniture
    # the room mesh bounds the air: its normals point into the room (negative signed volume)
    assert mesh.volume < 0


def test_splits_every_test_every_th_view(object_scene):
    splits = [f.split for f in object_scene.frames]
    assert [i for i, s in enumerate(splits) if s == "test"] == [0, 8]


def test_subpixel_grid_is_centred():
    from neudon_core.synthetic.render import subpixel_offsets

    assert np.array_equal(subpixel_offsets(1), [[0.5, 0.5]])
    for k in (2, 3):
        o = subpixel_offsets(k)
        assert len(o) == k * k and np.allclose(o.mean(0), 0.5) and o.min() > 0 and o.max() < 1


def test_pixel_centre_rays_hit_where_the_camera_projects(object_scene):
    """A ray through pixel centre (u+0.5, v+0.5) must hit a point that Camera.project maps back there."""
    mesh = trimesh.load(object_scene.gt_mesh_path(), force="mesh")
    spec = ShaderSpec("object", DEFAULTS["object"].frame)
    r = MeshRenderer(mesh.vertices, mesh.faces, spec, spp=1)
    for f in object_scene.frames[:3]:
        cam = f.camera
        yy, xx = np.mgrid[0 : cam.height, 0 : cam.width]
        pix = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], 1)
        hit, pts, _, t = r.cast(*pixel_rays(cam, pix))
        uv, z = cam.project(pts)
        assert hit.sum() > 50
        assert np.abs(uv - pix[hit]).max() < 1e-3
        assert np.allclose(z, t[hit], rtol=1e-4)  # directions have unit z: t is the depth


def test_gt_vertices_project_onto_the_masks(object_scene):
    """Scene-model projection of every GT vertex lands on the stored mask (conventions agree)."""
    import scipy.ndimage as ndi

    from neudon_core.scene.images import read_rgb

    mesh = trimesh.load(object_scene.gt_mesh_path(), force="mesh")
    for i, f in enumerate(object_scene.frames):
        cam = f.camera
        uv, z = cam.project(mesh.vertices)
        assert np.all(z > 0)
        px = np.floor(uv).astype(int)
        inside = (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
        assert inside.all(), "the whole object must be in view"
        coverage = read_rgb(object_scene.mask_path(i))[..., 0] > 0  # any sub-pixel ray hit
        m = ndi.binary_dilation(coverage, iterations=1)
        assert m[px[:, 1], px[:, 0]].all()
        # and the silhouette is no larger than the projected mesh (bounding boxes agree to a pixel)
        ys, xs = np.nonzero(coverage)
        assert abs(xs.min() - px[:, 0].min()) <= 1 and abs(xs.max() - px[:, 0].max()) <= 1
        assert abs(ys.min() - px[:, 1].min()) <= 1 and abs(ys.max() - px[:, 1].max()) <= 1


def test_object_fully_in_view_with_defaults():
    d = DEFAULTS["object"]
    mesh = object_mesh(64)
    for cam in object_cameras_normalized(d.n_views, d.width, d.height, d.fov_deg, seed=0):
        uv, z = cam.project(mesh.vertices)
        assert np.all(z > 1.0)
        margin = 0.02 * d.width
        assert uv.min() > margin and uv[:, 0].max() < d.width - margin and uv[:, 1].max() < d.height - margin


def test_textured_and_textureless_parts():
    mesh = object_mesh(64)
    pts, _ = trimesh.sample.sample_surface(mesh, 20000, seed=0)
    albedo, part = object_albedo(pts)
    for i, name in enumerate(OBJECT_PARTS):
        sel = part == i
        assert sel.sum() > 100, name
        spread = np.ptp(albedo[sel], axis=0).max()
        if name in ("torus", "dent"):
            assert spread == 0.0, name  # textureless: constant albedo
        else:
            assert spread > 0.3, name  # textured


def test_generation_is_deterministic_and_seeded(tmp_path):
    kw = dict(n_views=3, width=24, height=24, mesh_resolution=64, progress=False)
    a = generate_scene(tmp_path / "a", seed=3, **kw)
    b = generate_scene(tmp_path / "b", seed=3, **kw)
    c = generate_scene(tmp_path / "c", seed=4, **kw)
    for i in range(3):
        assert np.array_equal(a.frames[i].camera.c2w, b.frames[i].camera.c2w)
        assert np.array_equal(a.load_image(i), b.load_image(i))
    assert not np.allclose(a.frames[0].camera.c2w, c.frames[0].camera.c2w)
    # regenerating into a synthetic scene folder replaces it
    generate_scene(tmp_path / "a", seed=4, **kw)


def test_bad_arguments(tmp_path):
    with pytest.raises(ConfigError, match="kind"):
        generate_scene(tmp_path / "x", kind="garden")
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        generate_scene(tmp_path / "busy", n_views=2, width=16, height=16, progress=False)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"


def test_room_walls_plain_floor_and_objects_textured():
    from neudon_core.synthetic.geometry import ROOM_PARTS, room_albedo, room_mesh

    mesh = room_mesh()
    pts, fid = trimesh.sample.sample_surface(mesh, 40000, seed=0)
    normals = mesh.face_normals[fid]
    albedo, part = room_albedo(pts, normals)
    shell = part == ROOM_PARTS.index("shell")
    walls_ceiling = shell & (normals[:, 2] < 0.5)
    floor = shell & (normals[:, 2] > 0.5)
    assert walls_ceiling.sum() > 1000 and np.ptp(albedo[walls_ceiling], axis=0).max() == 0.0
    assert np.ptp(albedo[floor], axis=0).max() > 0.1
    for name in ("rug", "table_box", "ball"):
        sel = part == ROOM_PARTS.index(name)
        assert sel.sum() > 20 and np.ptp(albedo[sel], axis=0).max() > 0.3, name
    cab = part == ROOM_PARTS.index("cabinet")
    assert cab.sum() > 20 and np.ptp(albedo[cab], axis=0).max() == 0.0


@pytest.mark.e2e
@pytest.mark.parametrize("kind", ["object", "room"])
def test_default_scene_end_to_end(tmp_path, kind):
    """The scene the demo uses, at default size: valid, watertight, every image reproducible."""
    scene = generate_scene(tmp_path / kind, kind, progress=False)
    d = DEFAULTS[kind]
    assert len(scene.frames) == d.n_views and scene.frames[0].camera.width == d.width
    mesh = trimesh.load(scene.gt_mesh_path(), force="mesh")
    assert mesh.is_watertight and mesh.is_winding_consistent
    renders = render_views(scene)
    for i, r in enumerate(renders):
        assert np.abs(scene.load_image(i) - r).max() < TOL, f"view {i}"


def test_realistic_option_adds_noise_exposure_and_highlights(tmp_path):
    from neudon_core.scene.images import read_rgb
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.synthetic.render import REALISTIC

    kw = dict(kind="object", n_views=3, width=40, height=40, spp=1, mesh_resolution=48, progress=False)
    clean = generate_scene(tmp_path / "clean", **kw)
    real = generate_scene(tmp_path / "real", realism="realistic", **kw)
    assert real.source["synthetic"]["realism"]["noise"] == REALISTIC.noise
    assert clean.source["synthetic"]["realism"]["noise"] == 0.0
    a, b = read_rgb(tmp_path / "clean/images/001.png"), read_rgb(tmp_path / "real/images/001.png")
    diff = (b - a)[(a > 0.05).all(-1) & (a < 0.95).all(-1)]  # away from clipping
    assert 0.005 < float(diff.std()) < 0.2  # noise and exposure, not a different picture
    # the same seed draws the same photo effects: the generator stays deterministic
    again = generate_scene(tmp_path / "again", realism="realistic", **kw)
    assert (read_rgb(tmp_path / "again/images/001.png") == b).all()
    assert again.source["synthetic"] == real.source["synthetic"]
