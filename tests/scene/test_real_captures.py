"""What a user's capture needs beyond the masked demo: background by what the scene has, a bounded SDF
variance, downscaled training images, and a health check that names the likely cause."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from neudon_core.fields.fieldset import FieldSet, bound_variance, variance_cap
from neudon_core.render.renderer import RenderOutput
from neudon_core.scene.model import Scene
from neudon_core.train import fit, resolve_config
from neudon_core.scene.backdrop import plain_backdrop
from neudon_core.train.backgrounds import choose_background
from neudon_core.train.health import HealthCheck, HealthConfig
from neudon_core.train.trainer import Trainer, downscale_factor

TINY = ["train.rays=64", "proposal.samples=16,8", "proposal.n_final=8", "grid.n_levels=4", "grid.log2_table=12",
        "model.geo_hidden=16", "model.z_dim=16", "model.unc_hidden=16", "model.color_hidden=16",
        "train.log_every=5", "train.preview_every=0", "train.eval_views=1", "train.ckpt_every=20", "train.chunk=512"]


def _scene(tmp_path_factory, name: str, masks: bool) -> Path:
    from neudon_core.synthetic.scenes import generate_scene

    out = tmp_path_factory.mktemp(name) / "scene"
    generate_scene(out, kind="object", n_views=6, width=24, height=24, spp=1, mesh_resolution=48, progress=False,
                   test_every=3, masks=masks)
    return out


@pytest.fixture(scope="module")
def masked(tmp_path_factory) -> Path:
    return _scene(tmp_path_factory, "masked", True)


@pytest.fixture(scope="module")
def unmasked(tmp_path_factory) -> Path:
    return _scene(tmp_path_factory, "unmasked", False)


def _with_busy_border(scene: Scene, tmp: Path) -> Scene:
    """The unmasked scene with random noise painted over the image borders (a real surrounding)."""
    from neudon_core.scene.images import write_image

    rng = np.random.default_rng(0)
    for i in range(len(scene.frames)):
        img = scene.load_image(i)
        img[:3], img[-3:], img[:, :3], img[:, -3:] = (rng.random(img[:3].shape), rng.random(img[-3:].shape),
                                                       rng.random(img[:, :3].shape), rng.random(img[:, -3:].shape))
        write_image(tmp / scene.frames[i].file, img)
    (tmp / "scene.json").write_text(scene.path.read_text())
    return Scene.load(tmp, check_files=False)


def test_generator_leaves_masks_out_on_request(unmasked, masked):
    s = Scene.load(unmasked)
    assert all(f.mask is None for f in s.frames) and not (unmasked / "masks").exists()
    assert not s.has_masks() and Scene.load(masked).has_masks()
    assert s.source["synthetic"]["masks"] is False


def test_background_by_what_the_scene_has(masked, unmasked, tmp_path):
    m, u = Scene.load(masked), Scene.load(unmasked)
    assert choose_background("auto", m)[0] == "none"
    model, why, rgb = choose_background("auto", u)
    assert model == "constant" and "plain backdrop" in why and np.allclose(rgb, 1.0, atol=0.02)
    (tmp_path / "images").mkdir()
    busy = _with_busy_border(u, tmp_path)
    assert not plain_backdrop(busy)[0]
    assert choose_background("auto", busy)[0] == "nerf++"
    assert choose_background("nerf++", m)[0] == "nerf++"  # --set wins
    u.background = "nerf++"
    assert choose_background("auto", u) == ("nerf++", "recorded in scene.json", None)
    for kind, want in (("indoor", "none"), ("outdoor", "nerf++")):
        m.kind = kind
        assert choose_background("auto", m)[0] == want


def test_scene_json_keeps_a_recorded_background(masked, tmp_path):
    import shutil

    shutil.copytree(masked, tmp_path / "s")
    s = Scene.load(tmp_path / "s")
    s.background = "constant"
    s.save()
    assert Scene.load(tmp_path / "s").background == "constant"
    from neudon_core.errors import InputError

    s.background = "sky"
    with pytest.raises(InputError, match="unknown background"):
        s.save()


def test_fit_resolves_the_background_into_the_run_config(unmasked, tmp_path):
    import json

    seen = {}
    fit(unmasked, tmp_path / "run", resolve_config("baseline", "cpu", 8, TINY), show_progress=False, stop_at=6,
        on_start=lambda c, step, dev, info: seen.update(info))
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["render"]["background"] == "constant" and "plain backdrop" in seen["background"]
    # resuming with the same flags resolves the same way, so the config check passes
    res = fit(unmasked, tmp_path / "run", resolve_config("baseline", "cpu", 8, TINY), resume=True, show_progress=False)
    assert res.step == 8


def test_constant_background_is_learned(unmasked):
    cfg = resolve_config("baseline", "cpu", 10, TINY + ["render.bg_init=0.5,0.5,0.5"])
    tr = Trainer(Scene.load(unmasked), cfg, torch.device("cpu"))
    assert cfg.render.background == "constant" and cfg.render.bg_init == (0.5, 0.5, 0.5)  # an explicit init stays
    before = tr.fields.background.color().detach().clone()
    for _ in range(10):
        tr.step()
    after = tr.fields.background.color().detach()
    assert (after > before).all()  # pulled toward the white backdrop


def test_variance_bound_is_smooth_and_tight():
    v = torch.tensor([1e-6, 1e-4, 1e-2, 1.0, 84.0], requires_grad=True)
    cap = variance_cap(3.0, 0.01)
    assert cap == pytest.approx(9e-4)
    b = bound_variance(v, cap)
    assert float(b.detach().max()) <= cap
    assert float(b[0].detach()) == pytest.approx(1e-6, rel=1e-6)  # identity far below the cap
    b.sum().backward()
    assert (v.grad > 0).all()
    assert bound_variance(v, 0.0) is v  # 0 = off


def test_unmasked_object_keeps_the_variance_bounded(unmasked, tmp_path):
    """The failure of issue 15: without a background model the variance ran to 84; with the bound it
    stays below the cap whatever the background."""
    import json

    res = fit(unmasked, tmp_path / "run", resolve_config("neudonatello", "cpu", 40, TINY + ["render.background=none"]),
              show_progress=False)
    recs = [json.loads(line) for line in (res.run_dir / "log.jsonl").read_text().splitlines()]
    vals = [(r["var_mean"], r["var_cap"]) for r in recs if "var_mean" in r]
    assert vals and all(np.isfinite(v) and v <= c for v, c in vals)
    assert max(v for v, _ in vals) < 0.1


def test_downscale_shrinks_images_and_intrinsics(masked):
    s = Scene.load(masked)
    d = s.downscaled(2)
    c0, c1 = s.frames[0].camera, d.frames[0].camera
    assert (c1.width, c1.height) == (12, 12) and c1.fx == pytest.approx(c0.fx / 2) and c1.cx == pytest.approx(c0.cx / 2)
    assert d.load_image(0).shape == (12, 12, 3) and d.load_mask(0).shape == (12, 12)
    assert np.allclose(d.load_image(0).mean(), s.load_image(0).mean(), atol=0.01)
    cfg = resolve_config("baseline", "cpu", 5, TINY)
    assert downscale_factor(cfg, s) == 1  # 24 px is within the cpu profile's max_side
    cfg.train.max_side = 10
    assert downscale_factor(cfg, s) == 3
    cfg.train.downscale = 2
    assert downscale_factor(cfg, s) == 2
    tr = Trainer(s, cfg, torch.device("cpu"))
    assert tr.data.n_pixels == 4 * 12 * 12  # 4 training views at half size
    from neudon_core.errors import InputError

    with pytest.raises(InputError, match="not saved"):
        d.save()


def _rec(step, psnr, **kw):
    return {"step": step, "psnr": psnr, "s_mean": 0.05, **kw}


def test_health_check_names_a_flat_psnr_and_its_cause(unmasked):
    s = Scene.load(unmasked)
    cfg = resolve_config("neudonatello", "cpu", 1000, ["render.background=none"])
    hc = HealthCheck(cfg, s, HealthConfig(min_step=100))
    said = []
    for step in range(25, 400, 25):
        said += hc.update(step, _rec(step, 7.0 + 0.01 * step / 25))
    assert len(said) == 1 and "not working" in said[0] and "no background model" in said[0]
    good = HealthCheck(resolve_config("neudonatello", "cpu", 1000), s, HealthConfig(min_step=100))
    assert not sum((good.update(st, _rec(st, 12 + 10 * st / 400)) for st in range(25, 400, 25)), [])


def test_health_check_after_a_resume_measures_from_the_run_start(unmasked):
    """A healthy fit resumed late (PSNR 12 -> 22 dB before, flat near 22 after): the seeded history keeps it
    quiet; without the history the flat stretch alone would read as 'not working'."""
    s = Scene.load(unmasked)
    cfg = resolve_config("neudonatello", "cpu", 1000)
    before = [_rec(st, 12 + 10 * st / 500) for st in range(25, 525, 25)]
    after = [(st, _rec(st, 22.0 - 0.001 * st)) for st in range(525, 800, 25)]
    seeded = HealthCheck(cfg, s, HealthConfig(min_step=100))
    seeded.seed(before)
    assert not sum((seeded.update(st, r) for st, r in after), [])
    fresh = HealthCheck(cfg, s, HealthConfig(min_step=100))
    assert any("not working" in w for w in sum((fresh.update(st, r) for st, r in after), []))


def test_health_check_variance_opacity_and_cameras(unmasked):
    s = Scene.load(unmasked)
    cfg = resolve_config("neudonatello", "cpu", 1000, ["render.background=none"])
    hc = HealthCheck(cfg, s, HealthConfig(min_step=0))
    assert not hc.update(10, _rec(10, 15.0, var_mean=0.95, var_cap=1.0, var_raw_mean=3.0))  # at the bound: normal
    assert not hc.update(200, _rec(200, 15.0, var_mean=0.95, var_cap=1.0, var_raw_mean=5000.0))  # early: normal
    healthy = HealthCheck(cfg, s, HealthConfig(min_step=0))  # saturated but fitting well: no warning
    assert not healthy.update(300, _rec(300, 28.0, var_mean=0.95, var_cap=1.0, var_raw_mean=5000.0))
    w = hc.update(300, _rec(300, 15.0, var_mean=0.95, var_cap=1.0, var_raw_mean=5000.0, acc_mean=0.999))
    assert any("runs away" in x for x in w) and any("opacity" in x for x in w)
    assert not hc.update(315, _rec(315, 15.0, var_mean=0.95, var_cap=1.0, var_raw_mean=5000.0, acc_mean=0.999))

    class FakeTrainer:  # a field that is negative everywhere: every camera inside the solid
        scene, device = s, torch.device("cpu")

        class fields:
            class geometry:
                @staticmethod
                def sdf(x):
                    return -torch.ones(x.shape[0], 1)

    s2 = Scene.load(unmasked)
    s2.normalization.scale /= 10  # cameras inside the unit sphere, so the field there counts
    FakeTrainer.scene = s2
    hc2 = HealthCheck(cfg, s2, HealthConfig(min_step=0, camera_every=1))
    assert any("inside the solid" in x for x in hc2.update(5, _rec(5, 20.0), FakeTrainer()))


def test_fieldset_builds_each_background(masked):
    for bg, typ in (("none", type(None)), ("constant", "ConstantBackground"), ("nerf++", "BackgroundField")):
        cfg = resolve_config("baseline", "cpu", 5, TINY + [f"render.background={bg}"])
        f = FieldSet(cfg, 4, "object")
        assert (f.background is None) if typ is type(None) else type(f.background).__name__ == typ


def test_background_colour_without_view_direction():
    """`model.bg_view_dependent=false`: the same point seen from two directions has one colour (a diffuse
    surrounding); the default keeps NeRF++'s direction input."""
    torch.manual_seed(0)
    x = torch.tensor([[1.5, 0.2, -0.3]]).expand(2, 3)
    d = torch.nn.functional.normalize(torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.3, 1.0]]), dim=-1)
    for flag, same in (("false", True), ("true", False)):
        cfg = resolve_config("baseline", "cpu", 5, TINY + ["render.background=nerf++", f"model.bg_view_dependent={flag}"])
        bg = FieldSet(cfg, 4, "object").background
        with torch.no_grad():
            for p in bg.rgb.parameters():  # freshly initialised heads are near-constant: make the input matter
                p.normal_(0.0, 1.0)
            _, rgb = bg(x, d)
        assert torch.allclose(rgb[0], rgb[1]) == same


def test_colour_loss_inside_masks_when_the_outside_is_not_one_colour(masked, tmp_path):
    """DTU's masked-out pixels are a white table in some views and a dark lab in others: fitting them to one
    colour fights the mask loss, so the colour loss keeps to the masks there (NeuS); the demo's white
    backdrop keeps it everywhere."""
    import shutil

    from neudon_core.scene.images import write_image

    cfg = resolve_config("baseline", "cpu", 5, TINY)
    plain = Trainer(Scene.load(masked), cfg, torch.device("cpu"))
    assert plain.data.plain_outside and not plain.rgb_in_mask
    shutil.copytree(masked, tmp_path / "s")
    s = Scene.load(tmp_path / "s")
    for i in range(0, len(s.frames), 2):  # half the views: a dark backdrop
        img, m = s.load_image(i), s.load_mask(i)
        img[~m] = 0.05
        write_image(tmp_path / "s" / s.frames[i].file, img)
    tr = Trainer(Scene.load(tmp_path / "s"), resolve_config("baseline", "cpu", 5, TINY), torch.device("cpu"))
    assert not tr.data.plain_outside and tr.rgb_in_mask
    batch = tr.data.sample(64)
    z = torch.zeros(64)
    out = RenderOutput(rgb=torch.where(batch["mask"][:, None], batch["rgb"], 1 - batch["rgb"]), acc=batch["mask"].float(),
                       weights=torch.ones(64, 1), depth=z, normal=torch.zeros(64, 3), f=z, grad=torch.zeros(1, 3),
                       x=torch.zeros(64, 3), scale=z, mids=torch.ones(64, 1), edges=torch.ones(64, 2), scale_map=z,
                       t_star=torch.ones(64))
    tr.cfg.loss.eikonal = 0.0
    _, parts = tr.losses(batch, out, 0)
    assert float(parts["rgb"]) == 0.0  # errors outside the masks do not count
    forced = Trainer(Scene.load(tmp_path / "s"), resolve_config("baseline", "cpu", 5, TINY + ["loss.rgb_region=all"]),
                     torch.device("cpu"))
    assert not forced.rgb_in_mask


def test_prepare_can_drop_masks_and_record_a_background(tmp_path):
    from neudon_core.scene.formats import ReaderOptions
    from neudon_core.scene.formats.common import finish_scene
    from neudon_core.scene.model import Camera, Frame
    from neudon_core.scene.images import write_image
    from neudon_core.scene.formats.common import write_mask

    out = tmp_path / "scene"
    frames = []
    for i in range(4):
        write_image(out / "images" / f"{i}.png", np.full((8, 8, 3), 0.5))
        write_mask(out / "masks" / f"{i}.png", np.ones((8, 8), bool))
        c2w = np.eye(4)
        c2w[:3, 3] = [np.cos(i), np.sin(i), 0.0]
        frames.append(Frame(f"images/{i}.png", Camera(8, 8, 8.0, 8.0, 4.0, 4.0, c2w), mask=f"masks/{i}.png"))
    from neudon_core.scene.model import Normalization

    s = finish_scene(out, frames, "object", ReaderOptions(masks=False, bg_model="nerf++"), normalization=Normalization())
    assert not s.has_masks() and not (out / "masks").exists()
    again = Scene.load(out)
    assert again.background == "nerf++" and all(f.mask is None for f in again.frames)


def test_mesh_sanity_counts_components_and_faces_outside():
    from neudon_core.bench.real import mesh_sanity

    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [1.5, 0, 0], [1.6, 0, 0], [1.5, 0.1, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    s = mesh_sanity(v, f, "object")
    assert s == {"faces": 2, "largest_component": 0.5, "outside_roi": 0.5, "components": 2}
    assert mesh_sanity(v, f, "indoor")["outside_roi"] == 0.5
    assert mesh_sanity(v, f[:0], "object")["faces"] == 0


def test_mesh_beside_photo_lines_up_with_the_camera(tmp_path):
    import trimesh

    from neudon_core.report.mesh_view import cast_camera, save_mesh_beside_photo
    from neudon_core.scene.model import Camera
    from neudon_core.synthetic.scenes import look_at

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    cam = Camera(64, 48, 60.0, 60.0, 32.0, 24.0, look_at(np.array([0.0, -3.0, 0.0]), np.zeros(3)))
    n, hit = cast_camera(sphere.vertices, sphere.faces, cam)
    assert hit.shape == (48, 64) and hit[24, 32] and not hit[0, 0]
    # the sphere's projected radius is f * r / sqrt(d^2 - r^2) ~ 10.1 px
    assert abs(hit[24].sum() - 2 * 60 * 0.5 / np.sqrt(9 - 0.25)) <= 2
    centre = n[24, 32] / np.linalg.norm(n[24, 32])
    assert centre @ np.array([0.0, -1.0, 0.0]) > 0.99  # faces the camera
    p = save_mesh_beside_photo(sphere.vertices, sphere.faces, cam, np.zeros((48, 64, 3)), tmp_path / "x.png", "t")
    assert p.is_file() and p.stat().st_size > 1000


def test_bench_real_table_and_markdown():
    from neudon_core.bench.real import markdown_section, rich_table

    r = {"name": "dtu_scan24", "kind": "object", "masks": True, "background": "none", "image": "800x600",
         "psnr": 25.0, "psnr_mask": 27.5, "largest_component": 0.99, "outside_roi": 0.0, "faces": 1234,
         "s_per_it": 0.2, "fit_s": 600.0, "warnings": ["x"], "picture": "/tmp/pictures/dtu_scan24.png"}
    md = markdown_section([r, {"name": "fox", "not_run": True}], "neudon bench real")
    assert "25.00 (27.50)" in md and "99.0%" in md and "real/dtu_scan24.png" in md and "not run" in md
    assert rich_table([r]).row_count == 1


def test_object_meshes_keep_to_the_unit_sphere():
    """Rays of objects stay inside the unit sphere: the box corners' zero level is an extrapolation, cut."""
    from neudon_core.mesh.narrowband import extract_mesh

    class Plane:  # z = 0.3 everywhere in the box: a sheet reaching into the corners
        def sdf(self, x):
            return x[:, 2:3].reshape(-1) - 0.3

    box = extract_mesh(Plane(), res=32, block=16, colors=False, uncertainty=False, progress=False)
    ball = extract_mesh(Plane(), res=32, block=16, colors=False, uncertainty=False, progress=False, roi="sphere")
    assert ball.stats["faces_outside_roi"] > 0 and len(ball.faces) + ball.stats["faces_outside_roi"] == len(box.faces)
    c = ball.vertices[ball.faces].mean(1)
    assert (np.linalg.norm(c, axis=1) <= 1.0).all()
    # the kept disc has area pi (1 - 0.3^2), the whole sheet 4
    assert len(ball.faces) / len(box.faces) == pytest.approx(np.pi * (1 - 0.09) / 4, abs=0.03)


@pytest.mark.e2e
def test_bench_real_entry_end_to_end(unmasked, tmp_path, monkeypatch):
    """One capture through the bench's own prepare -> fit -> mesh -> picture, then reused from its cache."""
    import json

    from neudon_core.bench import real
    from neudon_core.scene.formats.transforms import export_transforms

    export_transforms(Scene.load(unmasked), unmasked / "transforms.json")
    cap = real.Capture("tiny", unmasked.name, "transforms", "transforms.json", what="tiny synthetic")
    monkeypatch.setattr(real, "CAPTURES", real.CAPTURES + (cap,))
    monkeypatch.setattr(real, "NAMES", real.NAMES + ("tiny",))
    cfg = real.RealBenchConfig(captures=("tiny",), data=unmasked.parent, out=tmp_path / "b", iters=12, res=32,
                               overrides=TINY, pictures=tmp_path / "pics")
    r = real.run_real_bench(cfg)[0]
    for k in ("psnr", "largest_component", "outside_roi", "faces", "s_per_it", "fit_s", "warnings", "background"):
        assert k in r, k
    assert r["background"] == "constant" and r["iters"] == 12 and r["s_per_it"] > 0
    assert (tmp_path / "pics" / "tiny.png").is_file()
    again = real.run_real_bench(cfg)[0]  # cached: same numbers, nothing re-run
    assert again == json.loads((tmp_path / "b" / "results" / "tiny.json").read_text())
    assert "tiny" in real.markdown_section([again], "neudon bench real")


@pytest.mark.e2e
def test_bench_real_builtin_entry_scores_its_own_mesh(tmp_path, monkeypatch):
    """The synthetic reference entry needs no shared data, scores F1 against its own mesh and says whether
    it held its time target (here an impossible one, so the table must say "over")."""
    from neudon_core.bench import real

    cap = real.Capture("tiny_demo", "", "builtin", kind="object", masks=False, budget_min=1e-6, views=6, size=32)
    monkeypatch.setattr(real, "CAPTURES", real.CAPTURES + (cap,))
    monkeypatch.setattr(real, "NAMES", real.NAMES + ("tiny_demo",))
    cfg = real.RealBenchConfig(captures=("tiny_demo",), data=tmp_path / "no-data", out=tmp_path / "b", iters=12,
                               res=32, overrides=TINY)
    r = real.run_real_bench(cfg)[0]
    assert r["masks"] is False and r["background"] != "none"
    assert 0.0 <= r["f1@0.01"] <= 1.0 and r["chamfer"] > 0
    assert r["total_s"] >= r["fit_s"] > 0 and r["budget_s"] == pytest.approx(6e-5)
    md = real.markdown_section([r], "neudon bench real")
    assert "(over 1e-06)" in md


def test_demo_nomask_is_a_bench_real_entry():
    from neudon_core.bench import real

    c = real.capture("demo_nomask")
    assert c.reader == "builtin" and c.masks is False and c.budget_min == 15.0
    assert "demo_nomask" in real.NAMES


def test_unmasked_object_in_a_real_surrounding_gets_the_frame_as_its_region(unmasked, tmp_path):
    """prepare: an unmasked object whose photos show a surrounding gets the sphere that holds the frame at
    its depth (cameras still outside); on a plain backdrop, or with masks, the fitted sphere stays."""
    from neudon_core.scene.formats import ReaderOptions, export_transforms, read_scene
    from neudon_core.scene.normalize import NormalizeConfig, frame_radius

    busy_src = tmp_path / "busy"
    (busy_src / "images").mkdir(parents=True)
    busy = _with_busy_border(Scene.load(unmasked), busy_src)  # the images with noisy borders
    export_transforms(busy, busy_src / "transforms.json")
    opts = ReaderOptions(kind="object", masks=False)
    grown = read_scene("transforms", busy_src / "transforms.json", tmp_path / "grown", opts)
    fixed = read_scene("transforms", busy_src / "transforms.json", tmp_path / "fixed",
                       ReaderOptions(kind="object", masks=False, normalize=NormalizeConfig(frame_roi=False)))
    cams = [f.camera for f in grown.frames]
    r_grown, r_fixed = 1 / grown.normalization.scale, 1 / fixed.normalization.scale
    nearest = min(np.linalg.norm(c.center - grown.normalization.center) for c in cams)
    assert r_grown > 1.01 * r_fixed
    assert r_grown == pytest.approx(min(frame_radius(cams, grown.normalization.center), 0.8 * nearest))
    assert "frame at its depth" in grown.source["region_of_interest"]
    src = tmp_path / "white"  # the same capture on its plain white backdrop: not grown
    (src / "images").mkdir(parents=True)
    for f in Scene.load(unmasked).frames:
        (src / f.file).write_bytes((unmasked / f.file).read_bytes())
    (src / "scene.json").write_text((unmasked / "scene.json").read_text())
    export_transforms(Scene.load(src, check_files=False), src / "transforms.json")
    white = read_scene("transforms", src / "transforms.json", tmp_path / "white_out", opts)
    assert 1 / white.normalization.scale == pytest.approx(r_fixed)
    assert "region_of_interest" not in white.source
