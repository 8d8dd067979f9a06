"""Geo-NeuS / NeuralWarp terms (issue 17): plane-induced warps, NCC, the sparse-point SDF loss, the presets."""

from __future__ import annotations

import json

import numpy as np
import torch

from neudon_core.train import multiview as MV


def _cam(center, target, f=60.0, w=64, h=48):
    from neudon_core.synthetic.scenes import look_at

    return np.array([f, f, w / 2, h / 2]), look_at(np.asarray(center, float), target, up=(0.0, 1.0, 0.0))


def _texture(X, Y):
    return 0.5 + 0.2 * np.sin(9.0 * X) + 0.2 * np.cos(11.0 * Y + 2.0 * X)


def _render_plane(intr, c2w, w=64, h=48, z0=2.0):
    """Grey image of the textured plane z = z0 (exact, no sampling error beyond the 8-bit storage)."""
    yy, xx = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    dc = np.stack([(xx - intr[2]) / intr[0], (yy - intr[3]) / intr[1], np.ones_like(xx)], -1)
    d = dc @ c2w[:3, :3].T
    t = (z0 - c2w[2, 3]) / d[..., 2]
    X = c2w[:3, 3] + t[..., None] * d
    return _texture(X[..., 0], X[..., 1])


def test_plane_warp_of_a_textured_plane_reproduces_the_source_view():
    cams = [_cam(np.array([0.0, 0.0, 0.0]), [0.0, 0.0, 2.0]), _cam(np.array([0.4, 0.1, 0.1]), [0.05, 0.0, 2.0])]
    grey = [_render_plane(i, c) for i, c in cams]
    rgb = torch.from_numpy(np.concatenate([np.repeat(np.round(g.reshape(-1, 1) * 255), 3, 1) for g in grey]).astype(np.uint8))
    wh = torch.tensor([[64, 48], [64, 48]])
    offsets = torch.tensor([0, 64 * 48, 2 * 64 * 48])
    imgs = MV.GreyImages(rgb, offsets, wh)
    intr = torch.tensor(np.stack([c[0] for c in cams]), dtype=torch.float32)
    c2w = torch.tensor(np.stack([c[1] for c in cams]), dtype=torch.float32)
    # reference pixels in the middle of view 0, the plane through their surface point
    pix = torch.tensor([[20.5, 20.5], [32.5, 24.5], [40.5, 30.5]])
    off = MV.patch_offsets(11)
    pr = pix[:, None] + off[None]
    x = torch.tensor([[0.0, 0.0, 2.0]]).expand(3, 3)
    n = torch.tensor([[0.0, 0.0, -1.0]]).expand(3, 3)
    uv, valid = MV.plane_warp(pr, intr[[0, 0, 0]], c2w[[0, 0, 0]], x, n, intr[[1, 1, 1]], c2w[[1, 1, 1]])
    assert bool(valid.all())
    warped, inside = imgs.sample(torch.ones(3, off.shape[0], dtype=torch.long), uv)
    ref, _ = imgs.sample(torch.zeros(3, off.shape[0], dtype=torch.long), pr)
    assert bool(inside.all())
    assert float((warped - ref).abs().max()) < 0.03  # bilinear interpolation of the 8-bit source view
    # a wrong plane (0.3 nearer) does not reproduce it
    uv2, _ = MV.plane_warp(pr, intr[[0, 0, 0]], c2w[[0, 0, 0]], x - torch.tensor([0.0, 0.0, 0.3]), n,
                           intr[[1, 1, 1]], c2w[[1, 1, 1]])
    wrong, _ = imgs.sample(torch.ones(3, off.shape[0], dtype=torch.long), uv2)
    assert float((wrong - ref).abs().max()) > 0.05
    # and the NCC of the right warp beats the wrong one
    right_ncc, wrong_ncc = MV.ncc(warped, ref), MV.ncc(wrong, ref)
    assert float(right_ncc.min()) > 0.97 and float((right_ncc - wrong_ncc).mean()) > 0.05


def test_ncc_of_a_patch_with_itself_is_one_and_ignores_gain_and_offset():
    a = torch.rand(4, 121)
    assert torch.allclose(MV.ncc(a, a), torch.ones(4), atol=1e-3)
    assert torch.allclose(MV.ncc(a, 2.0 * a + 0.1), torch.ones(4), atol=1e-3)
    assert torch.allclose(MV.ncc(a, -a), -torch.ones(4), atol=1e-3)


def test_sparse_point_sdf_loss_is_zero_on_the_zero_level():
    sphere = lambda p: p.norm(dim=-1) - 0.5  # noqa: E731
    p = torch.nn.functional.normalize(torch.randn(200, 3), dim=-1) * 0.5
    assert float(MV.sparse_point_sdf(sphere, p)) < 1e-6
    assert abs(float(MV.sparse_point_sdf(sphere, p * 1.2)) - 0.1) < 1e-5


def test_surface_crossing_finds_the_first_zero():
    t = torch.linspace(0, 2, 21)[None].expand(2, -1)
    f = torch.stack([0.7 - t[0], torch.full((21,), 0.3)])  # a zero at 0.7; no zero
    tz, has = MV.surface_crossing(f, t)
    assert bool(has[0]) and not bool(has[1]) and abs(float(tz[0]) - 0.7) < 1e-5


def test_occluded_source_view_is_masked():
    sphere = lambda p: p.norm(dim=-1) - 0.5  # noqa: E731
    x = torch.tensor([[0.0, 0.0, 0.5]])  # on the sphere's top
    centres = torch.tensor([[[0.0, 0.0, 3.0], [0.0, 0.0, -3.0]]])  # above: sees it; below: through the solid
    vis = MV.segment_visible(sphere, x, centres)
    assert vis.tolist() == [[True, False]]


def test_geo_neus_and_neuralwarp_presets_train_with_their_terms(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.train import fit
    from neudon_core.method.config import resolve_config

    import trimesh

    sc = generate_scene(tmp_path / "s", "object", n_views=16, width=40, height=40, spp=1, progress=False)
    sc.points = "points.npy"  # stand-ins for SfM points: samples of the true surface
    np.save(tmp_path / "s" / "points.npy", np.asarray(trimesh.load(sc.gt_mesh_path(), process=False).vertices)[::50])
    sc.save()
    for preset, terms in (("geo-neus", ("points", "ncc")), ("neuralwarp", ("warp",))):
        cfg = resolve_config(preset, "cpu", iters=3, overrides=["train.eval_views=0", "train.rays=256",
                                                                "loss.mv_start=0", "loss.mv_rays=64"])
        r = fit(tmp_path / "s", tmp_path / preset, cfg, show_progress=False)
        assert r.status == "done"
        logs = [json.loads(line) for line in (tmp_path / preset / "log.jsonl").read_text().splitlines()]
        seen = set().union(*[set(rec) for rec in logs])
        assert all(t in seen for t in terms), (preset, sorted(seen))


def test_sdf_slice_picture_of_a_sphere(tmp_path):
    from neudon_core.report.sdf_slice import save_sdf_slice, slice_grid
    from neudon_core.synthetic.scenes import generate_scene

    pts, (k, i, j) = slice_grid("y", 0.25, 8)
    assert pts.shape == (64, 3) and np.all(pts[:, 1] == 0.25) and (k, i, j) == (1, 0, 2)

    class Sphere:
        def sdf(self, x):
            return x.norm(dim=-1) - 0.5

    sc = generate_scene(tmp_path / "s", "object", n_views=2, width=16, height=16, spp=1, progress=False)
    out = save_sdf_slice(Sphere(), sc, tmp_path / "slice.png", "z", 0.0, res=64)
    import cv2

    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 100
