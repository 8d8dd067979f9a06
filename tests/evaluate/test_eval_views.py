"""`neudon eval RUN --views`: held-out photos scored by region and after an exposure fit."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from neudon_core.report.heldout_views import exposure_fit, psnr, score_view, ssim


def _photo(h=40, w=60, seed=0):
    rng = np.random.default_rng(seed)
    import cv2

    return np.clip(cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), 2.0) * 1.5 - 0.2, 0, 1)


def test_exposure_change_is_recovered_by_the_fit():
    gt = _photo()
    rgb = np.clip(gt * 0.8 + 0.05, 0, 1)  # the same picture at another exposure
    s = score_view(0, "v", {"rgb": rgb, "gt": gt, "acc": np.ones(gt.shape[:2])}, mask=None)
    assert s.psnr_right < 30 and s.psnr_right_exposure > 60  # a gain and offset fitted on the left half
    assert s.psnr_mask is None and s.surface_share == 1.0 and s.psnr_rest is None
    assert s.ssim < 1.0 and ssim(gt, gt) > 0.9999


def test_surface_and_rest_are_scored_apart():
    gt = _photo()
    h, w = gt.shape[:2]
    rgb = np.clip(gt + 0.1 * np.random.default_rng(2).standard_normal(gt.shape), 0, 1)
    acc = np.zeros((h, w), np.float32)
    acc[:, : w // 3] = 1.0  # the SDF covers the left third
    rgb[:, : w // 3] = gt[:, : w // 3]  # ... and renders it exactly
    s = score_view(0, "v", {"rgb": rgb, "gt": gt, "acc": acc}, mask=acc > 0.5)
    assert abs(s.surface_share - (w // 3) / w) < 1e-9
    assert s.psnr_surface > 100 and s.psnr_mask > 100  # exact there (the PSNR floor is 120 dB)
    assert s.psnr_rest < 25 and s.psnr < s.psnr_surface


def test_exposure_fit_is_least_squares_per_channel():
    gt = _photo(seed=1)
    rgb = gt[..., ::-1].copy()  # channels swapped: no gain fixes that
    fit = np.ones(gt.shape[:2], bool)
    fitted = exposure_fit(rgb, gt, fit)
    for c in range(3):  # a least-squares fit never scores below the best constant
        assert ((fitted[..., c] - gt[..., c]) ** 2).mean() <= ((gt[..., c].mean() - gt[..., c]) ** 2).mean() + 1e-9
    assert psnr(fitted, gt) < 40


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "neudon_cli.app", *map(str, args)], capture_output=True, text=True)


def test_eval_views_end_to_end(tiny_scene, tmp_path):
    run = tmp_path / "run"
    p = _cli("fit", tiny_scene, "-o", run, "--profile", "cpu", "--iters", 4, "--eval", "none")
    assert p.returncode == 0, p.stderr[-2000:]
    p = _cli("eval", run, "--views")
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads((run / "eval" / "views.json").read_text())
    assert len(res["views"]) == 2 and res["size"] == [24, 24]  # the tiny scene holds out 2 of its 6 views
    for v in res["views"]:
        assert 0 < v["psnr"] < 60 and -1 <= v["ssim"] <= 1 and 0 <= v["surface_share"] <= 1
    assert (run / "eval" / "views.png").stat().st_size > 1000
    assert "mean" in p.stdout and "views.png" in p.stdout + p.stderr
    mesh = tmp_path / "m.ply"
    mesh.write_text("ply\n")
    p = _cli("eval", mesh, "--views")
    assert p.returncode == 2 and "needs a run folder" in p.stderr and "Traceback" not in p.stderr
