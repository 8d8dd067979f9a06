"""The folder `prepare` writes a scene into: refused where writing would destroy user files, built aside and
swapped in whole.

Why: `-o` may name the input itself (COLMAP models, the user's notes), a folder of other files, or an
earlier scene. Writing in place deleted models and, when the new input then failed validation, left an old
scene.json pointing at new images. A scene is now written into a hidden sibling and renamed into place only
once it is complete and valid, so any failure leaves what was there untouched.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

from ...errors import InputError, NeudonError
from ...jsonfile import read_json
from ..model import FORMAT, SCENE_FILE

STAGE_PREFIX = ".neudon-stage-"
OLD_PREFIX = ".neudon-old-"


def is_neudon_scene(folder: Path) -> bool:
    try:
        d = read_json(Path(folder) / SCENE_FILE, "scene file", expect=None)
    except InputError:
        return False
    return isinstance(d, dict) and d.get("format") == FORMAT


def _holds(out: Path, src: Path) -> bool:
    """Replacing `out` would delete or overwrite `src` (the same folder, or `src` inside it)."""
    return src == out or src.is_relative_to(out)


def check_output(out: Path, inputs: Sequence[Path | None], force: bool) -> None:
    """One-line refusal when writing a scene to `out` could destroy anything that is not an older scene."""
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise InputError(f"{out}: output is a symbolic link to nothing; choose a folder")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: output exists and is not a folder")
    o = out.resolve()
    for p in inputs:
        if p is None:
            continue
        src = Path(p).resolve()
        src_dir = src if src.is_dir() else src.parent
        if _holds(o, src_dir):
            raise InputError(f"{out}: the output folder overlaps the input {p}; write the scene to a new folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not is_neudon_scene(out):
        raise InputError(f"{out}: folder is not empty and holds no neudon scene; refusing to write into it (choose a new folder)")
    if not force:
        raise InputError(f"{out}: already holds a scene; pass --force to replace it")


def clean_stale(out: Path) -> None:
    """Remove stage folders an interrupted prepare of this output left behind."""
    parent = Path(out).parent
    if not parent.is_dir():
        return
    for pre in (STAGE_PREFIX, OLD_PREFIX):
        for p in parent.glob(f"{pre}{Path(out).name}-*"):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def staged_scene(out: Path, inputs: Sequence[Path | None] = (), force: bool = False) -> Iterator[Path]:
    """Yield a hidden sibling folder to write the scene into; on success it replaces `out` in two renames."""
    out = Path(out)
    check_output(out, inputs, force)
    clean_stale(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f"{STAGE_PREFIX}{out.name}-", dir=out.parent))
    try:
        try:
            yield stage
        except NeudonError as e:  # name the user's output folder, not the hidden stage it was built in
            if str(stage) in str(e):
                raise type(e)(str(e).replace(str(stage), str(out))) from None
            raise
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f"{OLD_PREFIX}{out.name}-", dir=out.parent))
            old.rmdir()
            out.rename(old)
        stage.rename(out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
