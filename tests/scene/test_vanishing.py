"""The Manhattan frame from the photos' straight lines (scene/vanishing.py, issue 17)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from neudon_core.scene.model import Scene
from neudon_core.scene.vanishing import line_frame


def _angles_deg(axes: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per true axis (column), the angle to the nearest found axis, sign-free."""
    return np.degrees(np.arccos(np.clip(np.abs(truth.T @ axes).max(1), -1.0, 1.0)))


def _rot(ax: str, deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[ax]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Scene:
    from neudon_core.synthetic.scenes import generate_scene

    root = tmp_path_factory.mktemp("vroom") / "s"
    generate_scene(root, "room", n_views=32, width=160, height=120, spp=1, progress=False)
    return Scene.load(root)


def _up(frames) -> np.ndarray:
    return -np.array([f.camera.c2w[:3, 1] for f in frames]).mean(0)


def test_lines_give_the_room_axes(room):
    lf = line_frame(room.root, room.frames, _up(room.frames))
    assert lf is not None
    assert _angles_deg(lf.axes, np.eye(3)).max() < 1.0  # the built-in room is axis-aligned
    assert np.allclose(lf.axes.T @ lf.axes, np.eye(3), atol=1e-9)
    assert lf.axes[2, 2] > 0.99  # the third column is the vertical, on the cameras' up side


def test_the_frame_turns_with_the_cameras(room):
    """The same photos with every camera rotated by R (a capture in a tilted world frame): the axes are R's
    columns, the vertical 12 degrees from the world's z although the cameras' mean up moves with them."""
    r = _rot("z", 33.0) @ _rot("x", 12.0)
    t = np.eye(4)
    t[:3, :3] = r
    frames = [dataclasses.replace(f, camera=dataclasses.replace(f.camera, c2w=t @ f.camera.c2w)) for f in room.frames]
    lf = line_frame(room.root, frames, _up(frames))
    assert lf is not None
    assert _angles_deg(lf.axes, r).max() < 1.0


def test_no_lines_no_frame(tmp_path, room):
    """Photos without straight lines (smooth noise) fix no frame: None, so the prior falls back."""
    import cv2

    rng = np.random.default_rng(0)
    for f in room.frames[:8]:
        img = cv2.GaussianBlur(rng.uniform(0, 255, (120, 160, 3)).astype(np.float32), (0, 0), 6)
        (tmp_path / f.file).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(tmp_path / f.file), img.astype(np.uint8))
    assert line_frame(tmp_path, room.frames[:8], _up(room.frames[:8])) is None


def test_the_prior_keeps_line_axes_fixed_and_falls_back_to_refining(room):
    import torch

    from neudon_core.method.config import resolve_config
    from neudon_core.train.manhattan import manhattan_prior

    for axes, refine, said in (("lines", False, "line segments"), ("normals", True, "refined from the rendered")):
        cfg = resolve_config("baseline", "cpu", 10, ["loss.manhattan=0.05", f"loss.manhattan_axes={axes}"])
        m, note = manhattan_prior(cfg, room, torch.device("cpu"))
        assert m.refine is refine and said in note
    before = m.axes.clone()
    fixed, _ = manhattan_prior(resolve_config("baseline", "cpu", 10, ["loss.manhattan=0.05"]), room, torch.device("cpu"))
    tilted = torch.nn.functional.normalize(torch.tensor([[0.3, 0.0, 1.0]] * 64), dim=-1)
    start = fixed.axes.clone()
    fixed.loss(tilted, torch.ones(64, dtype=torch.bool))
    assert torch.equal(fixed.axes, start)  # lines: no drift toward the rendered normals
    m.loss(tilted, torch.ones(64, dtype=torch.bool))
    assert not torch.equal(m.axes, before)
