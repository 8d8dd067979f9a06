"""Issue 18, acceptance 2: random mutations of valid datasets through `prepare` never give a traceback or a hang,
and never touch a file outside -o."""

from __future__ import annotations

import json
import math
import shutil
import signal
import struct
from pathlib import Path

import numpy as np
import pytest

from test_adversarial import snapshot, transforms
from helpers import run_cli

CASES = 70  # per format: 210 mutations in all
VALUES = [None, "abc", [], {}, True, -1, 0, 1e308, -1e308, math.nan, math.inf, -math.inf, 2**63, [1, 2], "../x.png"]


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


def _paths(d, prefix=()):
    """Every key path of a JSON document (dict keys and list indices)."""
    out = []
    if isinstance(d, dict):
        items = d.items()
    elif isinstance(d, list):
        items = enumerate(d)
    else:
        return out
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


def mutate_json(d, rng):
    d = json.loads(json.dumps(d))
    paths = _paths(d)
    for _ in range(int(rng.integers(1, 4))):
        p = paths[int(rng.integers(len(paths)))]
        parent = d
        try:
            for k in p[:-1]:
                parent = parent[k]
            if rng.random() < 0.3 and isinstance(parent, dict):
                parent.pop(p[-1], None)
            else:
                parent[p[-1]] = VALUES[int(rng.integers(len(VALUES)))]
        except (KeyError, IndexError, TypeError):
            pass
    return d


def run_case(args, monkeypatch, capsys, watch: Path):
    before = snapshot(watch)
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(30)
    try:
        code, err = run_cli(args, monkeypatch, capsys)
    except Hang:
        pytest.fail(f"hang: {args}")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert code in (0, 2, 3), (args, err)
    if code:
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and "Traceback" not in err, (args, err)
    assert snapshot(watch) == before, args


def test_fuzz_transforms(tmp_path, monkeypatch, capsys):
    rng = np.random.default_rng(0)
    js = transforms(tmp_path / "data" / "ds")
    good = json.loads(js.read_text())
    for i in range(CASES):
        js.write_text(json.dumps(mutate_json(good, rng)))
        out = tmp_path / "out" / f"s{i}"
        run_case(["prepare", "--from", "transforms", js, "-o", out], monkeypatch, capsys, tmp_path / "data")
        shutil.rmtree(tmp_path / "out", ignore_errors=True)


def test_fuzz_cameras_sphere(tmp_path, monkeypatch, capsys):
    import cv2

    from helpers import ring_cameras

    rng = np.random.default_rng(1)
    scan = tmp_path / "data" / "scan"
    (scan / "image").mkdir(parents=True)
    cams = {}
    for i, c2w in enumerate(ring_cameras(4)):
        cv2.imwrite(str(scan / "image" / f"{i:06d}.png"), rng.integers(0, 255, (32, 48, 3), dtype=np.uint8))
        P = np.eye(4)
        P[:3, :4] = np.array([[40.0, 0, 24], [0, 40, 16], [0, 0, 1]]) @ np.linalg.inv(c2w)[:3, :4]
        cams[f"world_mat_{i}"] = P
        cams[f"scale_mat_{i}"] = np.diag([2.0, 2.0, 2.0, 1.0])
    bad_values = [np.full((4, 4), np.nan), np.full((4, 4), np.inf), np.zeros((4, 4)), np.eye(3), np.zeros(0),
                  np.array(["a"] * 16).reshape(4, 4), np.full((4, 4), 1e308), -np.eye(4), np.ones((2, 2, 2))]
    for i in range(CASES):
        m = dict(cams)
        for _ in range(int(rng.integers(1, 3))):
            k = sorted(m)[int(rng.integers(len(m)))]
            if rng.random() < 0.25:
                m.pop(k)
            else:
                m[k] = bad_values[int(rng.integers(len(bad_values)))]
        np.savez(scan / "cameras_sphere.npz", **m)
        run_case(["prepare", "--from", "dtu", scan, "-o", tmp_path / "out" / f"s{i}"], monkeypatch, capsys, tmp_path / "data")
        shutil.rmtree(tmp_path / "out", ignore_errors=True)


def test_fuzz_colmap_binaries(tmp_path, monkeypatch, capsys):
    from neudon_core.scene.formats import ReaderOptions, export_colmap, read_scene

    rng = np.random.default_rng(2)
    good = read_scene("transforms", transforms(tmp_path / "src"), tmp_path / "data" / "good", ReaderOptions(test_every=0))
    model = export_colmap(good, tmp_path / "data" / "model")
    originals = {p.name: p.read_bytes() for p in model.iterdir()}
    for i in range(CASES):
        for name, raw in originals.items():
            (model / name).write_bytes(raw)
        name = sorted(originals)[int(rng.integers(len(originals)))]
        raw = bytearray(originals[name])
        kind = rng.integers(3)
        if kind == 0 and len(raw) >= 8:  # a count
            at = int(rng.integers(0, max(1, len(raw) - 8)))
            raw[at : at + 8] = struct.pack("<Q", int(rng.choice([2**62, 2**32, 10**9, 0, 7])))
        elif kind == 1:  # flipped bytes
            for at in rng.integers(0, len(raw), 8):
                raw[int(at)] = int(rng.integers(256))
        else:  # truncated
            raw = raw[: int(rng.integers(0, len(raw)))]
        (model / name).write_bytes(bytes(raw))
        run_case(["prepare", "--from", "colmap", model, "--images", good.root / "images", "-o", tmp_path / "out" / f"s{i}"],
                 monkeypatch, capsys, tmp_path / "data")
        shutil.rmtree(tmp_path / "out", ignore_errors=True)
