"""Tanks and Temples trajectory `.log` files: per frame a header line `id id n` and a 4x4 camera-to-world.

Both the T&T reader (camera poses of an imported scene) and the T&T evaluation protocol (alignment of a
reconstruction's trajectory to the GT one) use this format, so it lives here once.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...atomic import write_text
from ...errors import InputError


def read_log(path: str | Path) -> list[np.ndarray]:
    """List of 4x4 camera-to-world matrices, in file order."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: trajectory .log file is missing")
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if len(rows) % 5 != 0:
        raise InputError(f"{path}: not a trajectory .log (expected blocks of 5 lines, got {len(rows)} lines)")
    poses = []
    for b in range(0, len(rows), 5):
        try:
            m = np.array([[float(v) for v in r] for r in rows[b + 1 : b + 5]], dtype=np.float64)
        except ValueError:
            raise InputError(f"{path}: non-numeric pose in block {b // 5}") from None
        if m.shape != (4, 4):
            raise InputError(f"{path}: pose block {b // 5} is not 4x4")
        poses.append(m)
    return poses


def write_log(path: str | Path, poses: list[np.ndarray]) -> Path:
    lines = []
    n = len(poses)
    for i, m in enumerate(poses):
        lines.append(f"{i} {i} {n}")
        for r in np.asarray(m, dtype=np.float64).reshape(4, 4):
            lines.append(" ".join(f"{v:.10f}" for v in r))
    return write_text(path, "\n".join(lines) + "\n")
