"""Atomic file writes: a temp file in the same folder, fsync, then rename.

Why: a crash or Ctrl-C in the middle of a write must never leave a half-written checkpoint, mesh or
scene.json in place of a good one.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temp path next to `target`; on success it replaces `target` in one rename.

    `suffix` defaults to the target's own suffix so writers that pick a format by extension
    (open3d, trimesh, cv2) still work.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    ext = suffix if suffix is not None else target.suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}{TEMP_MARK}", suffix=ext, dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        try:
            yield tmp_path
            with open(tmp_path, "rb+") as fh:
                os.fsync(fh.fileno())
        except OSError as e:  # a full disk mid-write: name the file the user asked for, not our temp name
            if e.filename in (None, str(tmp_path)):
                raise OSError(e.errno, f"{e.strerror or e}; the previous file, if any, is unchanged",
                              str(target)) from None
            raise
        os.chmod(tmp_path, _mode_for(target))
        os.replace(tmp_path, target)
        _fsync_dir(target.parent)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


TEMP_MARK = ".tmp-"


def sweep_stale(folder: str | os.PathLike) -> int:
    """Remove temp files an interrupted atomic write left in `folder` (call where one writer owns it)."""
    n = 0
    for p in Path(folder).glob(f".*{TEMP_MARK}*"):
        if p.is_file():
            try:
                p.unlink()
                n += 1
            except OSError:
                pass
    return n


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


_UMASK = _umask()


def _mode_for(target: Path) -> int:
    """The replaced file's own mode, else what open() would give under the umask (mkstemp's is 0600)."""
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_UMASK


def _fsync_dir(folder: Path) -> None:
    """Make the rename itself durable (a crash right after must not bring the old file back)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes(target: str | os.PathLike, data: bytes) -> Path:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def write_text(target: str | os.PathLike, text: str) -> Path:
    return write_bytes(target, text.encode("utf-8"))


def write_json(target: str | os.PathLike, obj: Any, indent: int = 2) -> Path:
    return write_text(target, json.dumps(obj, indent=indent, default=_json_default) + "\n")


def write_with(target: str | os.PathLike, writer: Callable[[Path], Any]) -> Path:
    """Run `writer(tmp_path)` and move the result into place (for library writers that take a path)."""
    with atomic_path(target) as tmp:
        if writer(tmp) is False:  # open3d's writers report failure (a full disk) by returning False
            raise OSError(f"{target}: writing failed (is the disk full?)")
    return Path(target)


def write_npy(target: str | os.PathLike, array: Any) -> Path:
    """A .npy written atomically (through a file handle: np.save would append .npy to the temp name)."""
    import numpy as np

    def save(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(array), allow_pickle=False)

    return write_with(target, save)


def _json_default(o: Any) -> Any:
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def check_free_space(target: str | os.PathLike, need_bytes: int, what: str = "this file") -> None:
    """Refuse a write the disk cannot hold before it starts (ENOSPC naming the target), so minutes of work
    end in a clear line rather than a half-written temp file; a 5 % margin covers headers and estimates."""
    import errno
    import shutil

    folder = Path(target).parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return  # cannot tell: the write itself will say
    need = int(need_bytes * 1.05)
    if need > free:
        raise OSError(errno.ENOSPC, f"{what} needs about {_size(need)} and the disk has {_size(free)} free; "
                      "free some space or write elsewhere (-o)", str(target))


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"

