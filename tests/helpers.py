"""Test helpers (plain functions and values; the fixtures are in conftest.py): where the real test data
lies with a skip when it is absent, the tiny training config, cameras and images for reader tests, the
CLI run in-process."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_data(*parts: str) -> Path:
    """Path into ../shared/data; skips the calling test with a clear message when it is absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared test data not found: {p}")
    return p


# a tiny but complete training config (small grid and MLPs, few rays and samples): a step takes milliseconds
TINY = ["train.rays=64", "proposal.samples=16,8", "proposal.n_final=8", "grid.n_levels=4", "grid.log2_table=12",
        "model.geo_hidden=16", "model.z_dim=16", "model.unc_hidden=16", "model.color_hidden=16",
        "train.log_every=5", "train.preview_every=0", "train.eval_views=0", "train.ckpt_every=20", "train.chunk=512"]




def look_at_c2w(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV-axes camera-to-world looking from `eye` at `target`."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def ring_cameras(n: int, radius: float = 3.0, target=(0.2, -0.1, 0.3), height: float = 1.0, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.1, 0.1)
        eye = np.asarray(target) + np.array([radius * np.cos(a), radius * np.sin(a), height])
        out.append(look_at_c2w(eye, np.asarray(target)))
    return out


def write_images(folder: Path, n: int, w: int = 48, h: int = 32, ext: str = ".png", seed: int = 0) -> list[Path]:
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(n):
        p = folder / f"img_{i:03d}{ext}"
        cv2.imwrite(str(p), rng.integers(0, 255, (h, w, 3), dtype=np.uint8))
        paths.append(p)
    return paths


def write_dtu_scan(root: Path, n: int = 4, w: int = 48, h: int = 32, f: float = 40.0, **world_mats) -> Path:
    """A DTU/NeuS scan folder (image/, cameras_sphere.npz) of random images on a ring; `world_mat_i=` replaces one."""
    write_images(root / "image", n, w, h)  # sorted by name, as the reader lists them
    cams = {}
    for i, c2w in enumerate(ring_cameras(n)):
        P = np.eye(4)
        P[:3, :4] = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]]) @ np.linalg.inv(c2w)[:3, :4]
        cams[f"world_mat_{i}"] = P
    np.savez(root / "cameras_sphere.npz", **{**cams, **world_mats})
    return root


def run_cli(args: list[str], monkeypatch, capsys, stdout: bool = False) -> tuple[int, str]:
    """Run `neudon ARGS` in-process; returns (exit code, stderr), or (exit code, stdout) for result tables."""
    from neudon_cli.app import main

    monkeypatch.setattr(sys, "argv", ["neudon", *map(str, args)])
    code = 0
    try:
        main()
    except SystemExit as e:
        code = int(e.code or 0)
    out = capsys.readouterr()
    return code, out.out if stdout else out.err
