"""Counts in COLMAP binary models checked against the file size before pycolmap reads them.

Why: pycolmap trusts every count. A points3D.bin claiming 2^62 points makes it allocate until the machine
runs out of memory (a hang, not an error). Walking the records with their real sizes costs a fraction of a
second and turns any such file into one line naming the file and the count.
"""

from __future__ import annotations

import struct
from pathlib import Path

from ...errors import InputError

# parameters per COLMAP camera model id (colmap/src/colmap/sensor/models.h)
CAMERA_PARAMS = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8, 5: 8, 6: 12, 7: 5, 8: 4, 9: 5, 10: 12, 11: 5}


class _Reader:
    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def take(self, fmt: str):
        n = struct.calcsize(fmt)
        if self.pos + n > len(self.data):
            raise InputError(f"{self.path}: truncated COLMAP file (record ends past byte {len(self.data)})")
        out = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += n
        return out

    def skip(self, n: int) -> None:
        if n < 0 or self.pos + n > len(self.data):
            raise InputError(f"{self.path}: truncated COLMAP file (record ends past byte {len(self.data)})")
        self.pos += n

    def count(self, what: str, min_size: int) -> int:
        (n,) = self.take("<Q")
        if n * min_size > len(self.data) - self.pos:
            raise InputError(f"{self.path}: claims {n} {what}, more than its {len(self.data)} bytes can hold")
        return n


def check_cameras(path: Path) -> None:
    r = _Reader(path)
    for _ in range(r.count("cameras", 24)):
        _, model, _, _ = r.take("<iiQQ")
        if model not in CAMERA_PARAMS:
            raise InputError(f"{path}: unknown camera model id {model}")
        r.skip(8 * CAMERA_PARAMS[model])


def check_images(path: Path) -> None:
    r = _Reader(path)
    for _ in range(r.count("images", 73)):
        r.skip(4 + 7 * 8 + 4)
        end = r.data.find(b"\0", r.pos)
        if end < 0:
            raise InputError(f"{path}: truncated COLMAP file (an image name has no end)")
        r.pos = end + 1
        r.skip(24 * r.count("2D points of an image", 24))


def check_points(path: Path) -> None:
    r = _Reader(path)
    for _ in range(r.count("3D points", 51)):
        r.skip(8 + 24 + 3 + 8)
        r.skip(8 * r.count("track elements of a point", 8))


def check_rigs(path: Path) -> None:
    """rigs.bin (COLMAP >= 3.12): per rig an id, a sensor count, the reference sensor, the others with a pose flag."""
    r = _Reader(path)
    for _ in range(r.count("rigs", 8)):
        _, n_sensors = r.take("<II")
        if n_sensors > (len(r.data) - r.pos) // 8 + 1:
            raise InputError(f"{path}: claims {n_sensors} sensors in a rig, more than its {len(r.data)} bytes can hold")
        if n_sensors > 0:
            r.skip(8)
        for _ in range(max(0, n_sensors - 1)):
            _, _, has_pose = r.take("<iIB")
            if has_pose:
                r.skip(56)


def check_frames(path: Path) -> None:
    """frames.bin (COLMAP >= 3.12): per frame ids, a pose and its data ids (16 bytes each)."""
    r = _Reader(path)
    for _ in range(r.count("frames", 68)):
        r.skip(4 + 4 + 56)
        (n,) = r.take("<I")
        if n * 16 > len(r.data) - r.pos:
            raise InputError(f"{path}: claims {n} data ids in a frame, more than its {len(r.data)} bytes can hold")
        r.skip(16 * n)


def check_binary_model(model_dir: Path) -> None:
    """Raise InputError for a binary model whose counts do not fit its files (text models are left to pycolmap)."""
    for name, check in (("rigs.bin", check_rigs), ("frames.bin", check_frames), ("cameras.bin", check_cameras),
                        ("images.bin", check_images), ("points3D.bin", check_points)):
        p = Path(model_dir) / name
        if p.is_file():
            check(p)
