"""Atomic writes never leave a partial file in place of a good one."""

from __future__ import annotations

import json

import pytest

from neudon_core.atomic import atomic_path, write_json


def test_write_json_roundtrip_and_no_temp_left(tmp_path):
    import numpy as np

    p = write_json(tmp_path / "a" / "x.json", {"v": np.float32(1.5), "m": np.eye(2)})
    assert json.loads(p.read_text()) == {"v": 1.5, "m": [[1.0, 0.0], [0.0, 1.0]]}
    assert [f.name for f in p.parent.iterdir()] == ["x.json"]


def test_failed_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "ckpt.bin"
    target.write_bytes(b"good")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("crash mid-write")
    assert target.read_bytes() == b"good"
    assert [f.name for f in tmp_path.iterdir()] == ["ckpt.bin"]


def test_temp_keeps_the_extension(tmp_path):
    with atomic_path(tmp_path / "mesh.ply") as tmp:
        assert tmp.suffix == ".ply"
        tmp.write_bytes(b"x")
    assert (tmp_path / "mesh.ply").read_bytes() == b"x"
