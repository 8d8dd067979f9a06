"""The Manhattan prior on plain pixels (ours, issue 17): plain pixels, the axes' refinement, the term."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from neudon_core.method.config import resolve_config
from neudon_core.train.manhattan import ManhattanPrior, initial_frame, plain_pixels


def test_plain_pixels_are_the_untextured_ones():
    yy, xx = np.mgrid[:32, :40]
    img = np.repeat((0.3 + 0.01 * xx)[..., None], 3, -1)  # smooth shading is plain
    img[:, 20:] = (0.2 + 0.6 * ((yy // 2 + xx // 2) % 2))[:, 20:, None]  # a fine checkerboard is not
    p = plain_pixels(img)
    assert p[:, :18].all() and not p[:, 20:38].any()


def test_axes_refine_to_a_tilted_room_and_the_term_vanishes_on_its_planes():
    tilt = np.deg2rad(20.0)
    true = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])  # columns: axes
    rng = np.random.default_rng(1)
    n = true[:, rng.integers(0, 3, 600)].T * rng.choice([-1.0, 1.0], (600, 1))
    n = torch.tensor(n + rng.normal(0, 0.02, n.shape), dtype=torch.float32)
    m = ManhattanPrior(torch.device("cpu"), up=np.array([0.0, 0.0, 1.0]))  # the cameras' up: 20 degrees off
    first = float(m.loss(n, torch.ones(600, dtype=torch.bool), "cos"))
    for _ in range(150):
        last = float(m.loss(n, torch.ones(600, dtype=torch.bool), "cos"))
    assert last < 0.002 and first > 0.03
    assert np.abs(np.abs(m.axes.numpy().T @ true).max(1) - 1).max() < 2e-3
    assert torch.allclose(m.axes.T @ m.axes, torch.eye(3), atol=1e-5)
    assert m.loss(n, torch.zeros(600, dtype=torch.bool)) is None  # too few plain rays: no term
    assert torch.allclose(initial_frame(np.array([0.0, 0.0, 2.0]))[:, 2], torch.tensor([0.0, 0.0, 1.0]))


def test_fit_of_a_room_logs_the_term_and_resumes_with_its_axes(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.train import fit

    generate_scene(tmp_path / "s", "room", n_views=6, width=32, height=24, spp=1, progress=False)
    cfg = resolve_config("baseline", "cpu", iters=6, overrides=["loss.manhattan=0.05", "loss.manhattan_from=0",
                                                                "train.eval_views=0", "train.rays=256", "train.log_every=1"])
    fit(tmp_path / "s", tmp_path / "run", cfg, stop_at=3, show_progress=False)
    ck = torch.load(tmp_path / "run" / "checkpoints" / "last.pt", weights_only=True)
    assert len(ck["extra"]["manhattan_axes"]) == 3
    assert fit(tmp_path / "s", tmp_path / "run", None, resume=True, show_progress=False).status == "done"
    logs = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert any(np.isfinite(rec.get("manhattan", np.nan)) for rec in logs)


def test_the_angle_form_pulls_a_small_tilt_that_the_cos_form_hardly_feels():
    m = ManhattanPrior(torch.device("cpu"), axes=np.eye(3))
    use = torch.ones(64, dtype=torch.bool)
    grads = {}
    for form in ("angle", "cos"):
        th = torch.full((64,), np.deg2rad(2.0), requires_grad=True)  # walls 2 degrees off the vertical axis
        n = torch.stack([torch.sin(th), torch.zeros_like(th), -torch.cos(th)], -1)  # facing down: sign-free
        v = m.loss(n, use, form)
        v.backward()
        grads[form] = float(th.grad.abs().sum())
        expect = np.deg2rad(2.0) if form == "angle" else 1 - np.cos(np.deg2rad(2.0))
        assert float(v.detach()) == pytest.approx(expect, rel=1e-3)
    assert grads["angle"] == pytest.approx(1.0, rel=1e-2)  # d|n - a|/d theta ~ 1 at any small angle
    assert grads["cos"] < 0.05 * grads["angle"]
