"""README's "Your own photos" quickstart, run as written on a small set of real phone frames.

The commands come from README.md itself, so the section cannot drift from what works; the test only points
them at its folders and shortens the fit (a few iterations of a tiny network) and the mesh (a coarse grid).
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys

import numpy as np
import pytest

from helpers import REPO, TINY, shared_data


def quickstart_commands() -> list[list[str]]:
    text = (REPO / "README.md").read_text()
    section = text.split("## Your own photos", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    return [shlex.split(line.split("#", 1)[0]) for line in block.splitlines() if line.startswith("neudon ")]


def test_readme_has_the_user_sections():
    text = (REPO / "README.md").read_text()
    assert "## Your own photos" in text and "## What a run folder holds" in text
    cmds = quickstart_commands()
    assert [c[1] for c in cmds] == ["prepare", "fit", "mesh"]


@pytest.mark.e2e
def test_quickstart_runs_on_phone_frames(tmp_path):
    import cv2
    import trimesh

    src = sorted(shared_data("fox", "images").iterdir())[::3]  # 23 frames, shrunk: SfM in seconds
    photos = tmp_path / "photos"
    photos.mkdir()
    for f in src:
        im = cv2.imread(str(f))
        s = 480 / max(im.shape[:2])
        cv2.imwrite(str(photos / f.name), cv2.resize(im, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))
    short = {"fit": ["--iters", "30", *sum((["--set", kv] for kv in TINY), [])],
             "mesh": ["--res", "64", "--block", "16", "--texture-size", "256"]}
    for cmd in quickstart_commands():
        args = [a.replace("photos/", str(photos)).replace("my-scene", str(tmp_path / "my-scene"))
                .replace("runs/my-run", str(tmp_path / "runs" / "my-run")).replace("my-run.obj", str(tmp_path / "my-run.obj"))
                for a in cmd[1:]]
        p = subprocess.run([sys.executable, "-m", "neudon_cli.app", *args, *short.get(cmd[1], [])], cwd=tmp_path,
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, (cmd, p.stderr[-2000:])
    assert (tmp_path / "runs" / "my-run" / "tensorboard").is_dir()
    m = trimesh.load(tmp_path / "my-run.obj", process=False)
    assert len(m.faces) > 0 and isinstance(m.visual, trimesh.visual.TextureVisuals)
    assert np.isfinite(m.vertices).all()
