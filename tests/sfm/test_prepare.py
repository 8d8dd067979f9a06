"""`neudon prepare`: bad input gives one line and exit 2; SfM on the real fox capture recovers its cameras."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from helpers import shared_data
from neudon_core.errors import ConfigError
from neudon_core.sfm.prepare import SfmConfig, choose_matcher, looks_like_video
from helpers import ring_cameras, run_cli, write_images


def _one_clean_line(code: int, err: str, needle: str) -> None:
    # progress bars aside (a bar drawn before its first step has no bar characters, only its "eta" column)
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and "━" not in ln and " eta " not in ln]
    assert code == 2, err
    assert len(lines) == 1, err
    assert "Traceback" not in err and needle in lines[0], err


def test_bad_image_folders_exit_2(tmp_path, monkeypatch, capsys):
    out = tmp_path / "scene"
    code, err = run_cli(["prepare", tmp_path / "nope", "-o", out], monkeypatch, capsys)
    _one_clean_line(code, err, "nope: image folder does not exist")

    (tmp_path / "empty").mkdir()
    code, err = run_cli(["prepare", tmp_path / "empty", "-o", out], monkeypatch, capsys)
    _one_clean_line(code, err, "empty: image folder is empty")

    (tmp_path / "txt").mkdir()
    (tmp_path / "txt" / "notes.txt").write_text("hello")
    code, err = run_cli(["prepare", tmp_path / "txt", "-o", out], monkeypatch, capsys)
    _one_clean_line(code, err, "txt: no image files")

    write_images(tmp_path / "two", 2)
    code, err = run_cli(["prepare", tmp_path / "two", "-o", out], monkeypatch, capsys)
    _one_clean_line(code, err, "only 2 images, at least 3 are needed")

    paths = write_images(tmp_path / "trunc", 4, 64, 48, ext=".jpg")
    data = paths[2].read_bytes()
    paths[2].write_bytes(data[: len(data) // 2])
    code, err = run_cli(["prepare", tmp_path / "trunc", "-o", out], monkeypatch, capsys)
    _one_clean_line(code, err, f"{paths[2]}: unreadable or truncated image")

    paths = write_images(tmp_path / "junk", 4)
    paths[1].write_bytes(b"not an image at all")
    code, err = run_cli(["prepare", tmp_path / "junk", "-o", out], monkeypatch, capsys)
    _one_clean_line(code, err, f"{paths[1]}: unreadable or truncated image")
    assert not (out / "scene.json").exists()


def test_bad_options_exit_2_before_sfm(tmp_path, monkeypatch, capsys):
    write_images(tmp_path / "imgs", 3)
    code, err = run_cli(["prepare", tmp_path / "imgs", "-o", tmp_path / "s", "--matcher", "magic"], monkeypatch, capsys)
    _one_clean_line(code, err, "'magic' is not one of 'auto', 'exhaustive', 'sequential'")
    code, err = run_cli(["prepare", tmp_path / "imgs", "-o", tmp_path / "s", "--kind", "planet"], monkeypatch, capsys)
    _one_clean_line(code, err, "'planet' is not one of 'object', 'indoor', 'outdoor'")
    code, err = run_cli(["prepare", tmp_path / "imgs", "-o", tmp_path / "s", "--from", "xyz"], monkeypatch, capsys)
    _one_clean_line(code, err, "Invalid value for '--from': 'xyz'")
    code, err = run_cli(["prepare", tmp_path / "imgs", "-o", tmp_path / "s", "--camera-model", "fisheye9"], monkeypatch, capsys)
    _one_clean_line(code, err, "--camera-model must be one of")
    code, err = run_cli(["prepare", tmp_path / "imgs", "-o", tmp_path / "s", "--mapper", "magic"], monkeypatch, capsys)
    _one_clean_line(code, err, "'magic' is not one of 'incremental', 'global'")


def test_sfm_registering_too_few_exits_2(tmp_path, monkeypatch, capsys):
    """Unrelated noise images: nothing to match, so SfM registers fewer than 3 and says so."""
    write_images(tmp_path / "noise", 4, 96, 64, seed=3)
    code, err = run_cli(["prepare", tmp_path / "noise", "-o", tmp_path / "s"], monkeypatch, capsys)
    _one_clean_line(code, err, "structure from motion")
    assert "noise" in err and "registered" in err
    assert not (tmp_path / "s" / "scene.json").exists()


def test_transforms_errors_through_cli(tmp_path, monkeypatch, capsys):
    root = tmp_path / "t"
    root.mkdir()
    frames = []
    for i, c2w in enumerate(ring_cameras(4)):
        size = (32, 40) if i == 3 else (32, 48)
        cv2.imwrite(str(root / f"{i}.png"), np.zeros((*size, 3), np.uint8))
        frames.append({"file_path": f"{i}.png", "transform_matrix": c2w.tolist()})
    (root / "transforms.json").write_text(json.dumps({"camera_angle_x": 0.8, "frames": frames}))
    code, err = run_cli(["prepare", "--from", "blender", root, "-o", tmp_path / "s"], monkeypatch, capsys)
    _one_clean_line(code, err, "3.png: image is 40x32 but 0.png is 48x32")
    (root / "3.png").unlink()
    code, err = run_cli(["prepare", "--from", "transforms", root, "-o", tmp_path / "s"], monkeypatch, capsys)
    _one_clean_line(code, err, "3.png: image referenced by transforms.json (frame 3) does not exist")


def test_matcher_choice():
    cfg = SfmConfig()
    assert choose_matcher([f"{i:04d}.jpg" for i in range(67)], cfg) == "exhaustive"
    assert choose_matcher([f"IMG_{i:04d}.JPG" for i in range(150)], cfg) == "sequential"
    assert choose_matcher([f"frame_{i:05d}.png" for i in range(40)], cfg) == "sequential"
    assert looks_like_video([f"{i:06d}.png" for i in range(10)]) and not looks_like_video(["a.jpg", "b.jpg"])
    assert choose_matcher([f"frame_{i:05d}.png" for i in range(40)], SfmConfig(matcher="exhaustive")) == "exhaustive"
    with pytest.raises(ConfigError):
        choose_matcher([], SfmConfig(matcher="nope"))


def test_from_colmap_cli_summary(tmp_path, monkeypatch, capsys):
    src = shared_data("figurine_colmap")
    code, out = run_cli(["prepare", "--from", "colmap", src, "-o", tmp_path / "s", "--test-every", "5"], monkeypatch, capsys,
                        stdout=True)
    assert code == 0, out
    assert "normalisation" in out and "23 (18 / 5)" in out  # the summary table is a result: stdout
    from neudon_core.scene import Scene

    assert len(Scene.load(tmp_path / "s").split_indices("test")) == 5


def camera_alignment_error(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Median centre error after the best similarity est -> gt, and the cameras' spread (RMS radius)."""
    import trimesh

    _, aligned, _ = trimesh.registration.procrustes(est, gt, reflection=False, translation=True, scale=True)
    err = np.linalg.norm(aligned - gt, axis=1)
    spread = float(np.sqrt(((gt - gt.mean(0)) ** 2).sum(1).mean()))
    return float(np.median(err)), spread


def test_alignment_error_detects_wrong_cameras():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(30, 3))
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R *= np.sign(np.linalg.det(R))
    est = 0.3 * gt @ R.T + 5.0
    med, spread = camera_alignment_error(est, gt)
    assert med < 1e-9 * spread
    med, spread = camera_alignment_error(est[rng.permutation(30)], gt)
    assert med > 0.1 * spread


@pytest.mark.slow
def test_fox_sfm_recovers_cameras(tmp_path):
    images = shared_data("fox", "images")
    from neudon_core.sfm.prepare import prepare

    scene, rep = prepare(images, tmp_path / "fox-scene")
    assert rep.registered >= 60 and rep.images_total == 67
    gt = json.loads((images.parent / "transforms.json").read_text())
    gt_c = {f["file_path"].split("/")[-1]: np.array(f["transform_matrix"])[:3, 3] for f in gt["frames"]}
    names = [f.file.split("/")[-1] for f in scene.frames]
    med, spread = camera_alignment_error(scene.camera_centers(), np.stack([gt_c[n] for n in names]))
    print(f"\nfox SfM: {rep.registered}/{rep.images_total} registered, median camera-centre error "
          f"{100 * med / spread:.3f}% of the camera spread")
    assert med < 0.01 * spread, (med, spread)
