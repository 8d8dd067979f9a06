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


def check_binary_model(model_dir: Path) -> None:
    """Raise InputError for a binary model whose counts do not fit its files (text models are left to pycolmap)."""
    for name, check in (("cameras.bin", check_cameras), ("images.bin", check_images), ("points3D.bin", check_points)):
        p = Path(model_dir) / name
        if p.is_file():
            check(p)
