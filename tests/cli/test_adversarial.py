"""Hostile datasets and output folders (issue 18): one line, the right exit code, nothing outside -o touched."""

from __future__ import annotations

import hashlib
import json
import os
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest

from neudon_core.scene.conventions import opencv_to_opengl
from helpers import ring_cameras, run_cli, write_dtu_scan

W, H, F = 48, 32, 40.0


def snapshot(root: Path, skip: Path | None = None) -> dict[str, str]:
    """sha256 of every file under root (except under `skip`), to prove nothing changed."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and (skip is None or not p.is_relative_to(skip)):
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def transforms(root: Path, names: list[str] | None = None, n: int = 4) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    frames = []
    for i, c2w in enumerate(ring_cameras(n)):
        name = names[i] if names else f"{i}.png"
        p = (root / name) if not Path(name).is_absolute() else Path(name)
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        frames.append({"file_path": name, "transform_matrix": opencv_to_opengl(c2w).tolist()})
    js = root / "transforms.json"
    js.write_text(json.dumps({"fl_x": F, "w": W, "h": H, "frames": frames}))
    return js


def one_line(code_err: tuple[int, str], code: int = 2) -> str:
    rc, err = code_err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert rc == code and len(lines) == 1 and "Traceback" not in err, (rc, err)
    return lines[0]


@pytest.mark.parametrize("bad", ["../../victim.png", "../outside/victim.png", "sub/../../victim.png"])
def test_transforms_paths_cannot_climb_out(tmp_path, monkeypatch, capsys, bad):
    data = tmp_path / "data" / "ds"
    transforms(data, names=["0.png", bad, "2.png", "3.png"])
    before = snapshot(tmp_path)
    msg = one_line(run_cli(["prepare", "--from", "transforms", data / "transforms.json", "-o", tmp_path / "out" / "s"], monkeypatch, capsys))
    assert "transforms.json" in msg and "leaves its folder" in msg
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "out" / "s").exists()


def test_transforms_absolute_paths_are_refused(tmp_path, monkeypatch, capsys):
    elsewhere = tmp_path / "elsewhere" / "1.png"
    data = tmp_path / "ds"
    transforms(data, names=["0.png", str(elsewhere), "2.png", "3.png"])
    msg = one_line(run_cli(["prepare", "--from", "transforms", data, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "absolute" in msg and str(elsewhere) in msg


def test_two_spellings_of_one_image_are_one_image(tmp_path, monkeypatch, capsys):
    data = tmp_path / "ds"
    transforms(data, names=["images/0.png", "images/../images/0.png", "images/2.png", "images/3.png"])
    msg = one_line(run_cli(["prepare", "--from", "transforms", data, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "appears twice" in msg


def test_colmap_image_names_cannot_climb_out(tmp_path, monkeypatch, capsys):
    import pycolmap

    from neudon_core.scene.formats import ReaderOptions, export_colmap, read_scene

    good = read_scene("transforms", transforms(tmp_path / "ds"), tmp_path / "good", ReaderOptions(test_every=0))
    model = export_colmap(good, tmp_path / "proj" / "sparse")
    rec = pycolmap.Reconstruction(str(model))
    victim = tmp_path / "victim.png"
    victim.write_bytes(b"precious")
    first = sorted(rec.images)[0]
    rec.images[first].name = "../../victim.png"
    rec.write_binary(str(model))
    before = snapshot(tmp_path)
    msg = one_line(run_cli(["prepare", "--from", "colmap", model, "--images", good.root / "images", "-o", tmp_path / "s"],
                           monkeypatch, capsys))
    assert "victim.png" in msg and "leaves its folder" in msg
    assert snapshot(tmp_path) == before


def test_prepare_in_place_is_refused(tmp_path, monkeypatch, capsys):
    from neudon_core.scene.formats import ReaderOptions, export_colmap, read_scene

    good = read_scene("transforms", transforms(tmp_path / "ds"), tmp_path / "good", ReaderOptions(test_every=0))
    proj = tmp_path / "proj"
    export_colmap(good, proj / "sparse" / "0")
    (proj / "project.ini").write_text("notes")
    before = snapshot(tmp_path)
    msg = one_line(run_cli(["prepare", "--from", "colmap", proj, "--images", good.root / "images", "-o", proj], monkeypatch, capsys))
    assert "overlaps the input" in msg
    assert snapshot(tmp_path) == before


def test_a_foreign_folder_is_never_written_into(tmp_path, monkeypatch, capsys):
    data = transforms(tmp_path / "ds")
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    for extra in ([], ["--force"]):
        msg = one_line(run_cli(["prepare", "--from", "transforms", data, "-o", out, *extra], monkeypatch, capsys))
        assert "holds no neudon scene" in msg
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_an_old_scene_survives_a_failing_replacement(tmp_path, monkeypatch, capsys):
    from neudon_core.scene import Scene

    data = transforms(tmp_path / "ds")
    out = tmp_path / "s"
    assert run_cli(["prepare", "--from", "transforms", data, "-o", out], monkeypatch, capsys)[0] == 0
    before = snapshot(out)
    msg = one_line(run_cli(["prepare", "--from", "transforms", data, "-o", out], monkeypatch, capsys))
    assert "--force" in msg
    bad = transforms(tmp_path / "bad")
    (tmp_path / "bad" / "2.png").write_bytes(b"not an image")
    one_line(run_cli(["prepare", "--from", "transforms", bad, "-o", out, "--force"], monkeypatch, capsys))
    assert snapshot(out) == before and Scene.load(out).frames
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".neudon-")] == []  # no stage left behind
    assert run_cli(["prepare", "--from", "transforms", data, "-o", out, "--force"], monkeypatch, capsys)[0] == 0


def test_an_unwritable_output_is_one_line_exit_3(tmp_path, monkeypatch, capsys):
    data = transforms(tmp_path / "ds")
    (tmp_path / "file").write_text("x")
    msg = one_line(run_cli(["prepare", "--from", "transforms", data, "-o", tmp_path / "file" / "s"], monkeypatch, capsys), code=3)
    assert "file" in msg


def test_atomic_writes_keep_the_usual_file_mode(tmp_path):
    from neudon_core.atomic import write_text

    old = os.umask(0o022)
    try:
        p = write_text(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(p.stat().st_mode) == 0o644
        p.chmod(0o600)
        write_text(p, "y")  # a replaced file keeps its own mode
        assert stat.S_IMODE(p.stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_a_writer_that_reports_failure_is_not_committed(tmp_path):
    from neudon_core.atomic import write_with

    target = tmp_path / "cloud.ply"
    target.write_text("old")
    with pytest.raises(OSError, match="writing failed"):
        write_with(target, lambda tmp: (Path(tmp).write_text("trunc"), False)[1])
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["cloud.ply"]


def test_a_disk_that_fills_during_a_mesh_write_keeps_the_old_mesh(tmp_path, monkeypatch):
    """ENOSPC halfway through the PLY: the old mesh stays byte-identical, no temp file is left, and the
    error names the mesh (the CLI prints it as one line, exit 3)."""
    import builtins
    import errno

    from neudon_core.mesh import ply

    target = tmp_path / "mesh.ply"
    v, f = np.random.rand(50, 3), np.random.randint(0, 50, (80, 3))
    ply.write_ply(target, v, f)
    before = target.read_bytes()
    real_open = builtins.open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.fh.close()

        def write(self, data):
            self.fh.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ply, "open", lambda p, mode="r", *a, **k: Full(real_open(p, mode, *a, **k)), raising=False)
    with pytest.raises(OSError) as ei:
        ply.write_ply(target, v * 2, f)
    assert ei.value.filename == str(target) and ei.value.errno == errno.ENOSPC
    assert target.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["mesh.ply"]


@pytest.mark.parametrize("field,value,needle", [
    ("w", "abc", "non-numeric"), ("w", None, "non-numeric"), ("w", float("inf"), "infinite"),
    ("fl_x", float("inf"), "infinite"), ("k1", float("nan"), "NaN"), ("k1", 1e6, "implausible distortion"),
])
def test_transforms_bad_intrinsics_are_one_line(tmp_path, monkeypatch, capsys, field, value, needle):
    js = transforms(tmp_path / "ds")
    d = json.loads(js.read_text())
    d[field] = value
    if field == "w":
        d["h"] = H
    js.write_text(json.dumps(d))  # json.dumps writes NaN / Infinity, as hand-edited files have them
    msg = one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "transforms.json" in msg and needle in msg


def test_hand_edited_scene_and_run_files_are_one_line(tiny_scene, tmp_path, monkeypatch, capsys):
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene, scene)
    d = json.loads((scene / "scene.json").read_text())
    d["normalization"]["scale"] = 1e-300
    (scene / "scene.json").write_text(json.dumps(d))
    assert "scale" in one_line(run_cli(["fit", scene, "-o", tmp_path / "r"], monkeypatch, capsys))
    assert "ckpt_every" in one_line(run_cli(["fit", tiny_scene, "-o", tmp_path / "r", "--set", "train.ckpt_every=0"], monkeypatch, capsys))
    for dev, needle in (("gpu", "--device must be"), ("cuda:7", "--device cuda:7")):
        assert needle in one_line(run_cli(["fit", tiny_scene, "-o", tmp_path / "r", "--device", dev], monkeypatch, capsys))
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"status": "done"}))
    (run / "config.json").write_text("{}")
    (run / "checkpoints" / "last.pt").write_bytes(b"")
    msg = one_line(run_cli(["mesh", run, "--res", "16"], monkeypatch, capsys))
    assert "run.json" in msg or "last.pt" in msg
    (run / "run.json").write_text(json.dumps({"status": "done", "scene": str(tiny_scene)}))
    assert "last.pt" in one_line(run_cli(["mesh", run, "--res", "16"], monkeypatch, capsys))


@pytest.mark.parametrize("part,patch", [("points3D.bin", 2**62), ("images.bin", 2**40), ("cameras.bin", 10**12)])
def test_colmap_counts_beyond_the_file_are_refused_before_pycolmap(tmp_path, monkeypatch, capsys, part, patch):
    """A count of 2^62 used to make pycolmap allocate until the machine ran out of memory."""
    import struct

    from neudon_core.scene.formats import ReaderOptions, export_colmap, read_scene

    good = read_scene("transforms", transforms(tmp_path / "ds"), tmp_path / "good", ReaderOptions(test_every=0))
    model = export_colmap(good, tmp_path / "model")
    p = model / part
    raw = bytearray(p.read_bytes())
    raw[:8] = struct.pack("<Q", patch)
    p.write_bytes(bytes(raw))
    msg = one_line(run_cli(["prepare", "--from", "colmap", model, "--images", good.root / "images", "-o", tmp_path / "s"],
                           monkeypatch, capsys))
    assert part in msg and str(patch) in msg


@pytest.mark.parametrize("bad,needle", [
    (np.full((4, 4), np.nan), "NaN"), (np.zeros((4, 4)), "singular"), (np.eye(3), "3x4 or 4x4"),
    (np.array([["a"] * 4] * 4), "not numeric"),
])
def test_dtu_bad_world_mat_is_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys, bad, needle):
    scan = write_dtu_scan(tmp_path / "scan", 4, W, H, F, world_mat_2=bad)
    msg = one_line(run_cli(["prepare", "--from", "dtu", scan, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "cameras_sphere.npz" in msg and "world_mat_2" in msg and needle in msg
    assert not (tmp_path / "s").exists() and [p.name for p in tmp_path.iterdir()] == ["scan"]


def test_fit_never_overwrites_another_runs_files(tiny_scene, tmp_path):
    from helpers import TINY

    from neudon_core.errors import InputError
    from neudon_core.train import fit, resolve_config

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{\"theirs\": 1}")
    (run / "log.jsonl").write_text("{\"step\": 500}\n")
    (run / "run.json").write_text(json.dumps({"step": 500, "status": "running"}))
    cfg = resolve_config("neudonatello", "cpu", 4, TINY)
    with pytest.raises(InputError, match="holds another run's config.json and log.jsonl"):
        fit(tiny_scene, run, cfg, show_progress=False)
    assert (run / "config.json").read_text() == "{\"theirs\": 1}"
    (run / "run.json").write_text(json.dumps({"step": 0, "status": "running"}))  # died before its first checkpoint
    (run / "checkpoints").mkdir()
    stale = run / "checkpoints" / ".last.tmp-abc123.pt"  # what a kill -9 in the middle of a save leaves
    stale.write_bytes(b"half a checkpoint")
    assert fit(tiny_scene, run, cfg, show_progress=False).step == 4
    assert not stale.exists()


def test_images_too_large_for_memory_are_refused_with_advice(tiny_scene, tmp_path, monkeypatch, capsys):
    from neudon_core import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 1000)
    msg = one_line(run_cli(["fit", tiny_scene, "-o", tmp_path / "r", "--set", "train.iters=2"], monkeypatch, capsys))
    assert "scene.json" in msg and "train images" in msg and "--downscale" in msg
    assert "--downscale must be" in one_line(run_cli(["fit", tiny_scene, "-o", tmp_path / "r", "--downscale", "0"], monkeypatch, capsys))


def test_eval_never_overwrites_foreign_report_files(tmp_path, monkeypatch, capsys):
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=2)
    a.export(tmp_path / "a.ply")
    out = tmp_path / "mine"
    out.mkdir()
    (out / "metrics.json").write_text("{\"my\": \"numbers\"}")
    msg = one_line(run_cli(["eval", tmp_path / "a.ply", "--gt", tmp_path / "a.ply", "-o", out], monkeypatch, capsys))
    assert "metrics.json" in msg and "--force" in msg and (out / "metrics.json").read_text() == "{\"my\": \"numbers\"}"
    assert run_cli(["eval", tmp_path / "a.ply", "--gt", tmp_path / "a.ply", "-o", tmp_path / "r"], monkeypatch, capsys)[0] == 0
    assert run_cli(["eval", tmp_path / "a.ply", "--gt", tmp_path / "a.ply", "-o", tmp_path / "r"], monkeypatch, capsys)[0] == 0


def test_mesh_to_an_impossible_folder_fails_before_the_work(tmp_path, monkeypatch, capsys):
    from neudon_core.mesh import runs as mesh_runs

    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError):
        mesh_runs.check_mesh_output(tmp_path / "file" / "m.ply")


def test_one_picture_in_two_formats_is_refused(tmp_path, monkeypatch, capsys):
    data = tmp_path / "ds"
    transforms(data, names=["a.png", "a.jpg", "b.png", "c.png"])
    msg = one_line(run_cli(["prepare", "--from", "transforms", data, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "a.png and a.jpg" in msg and "two formats" in msg


def test_mesh_refuses_a_write_the_disk_cannot_hold(tmp_path, monkeypatch, capsys):
    """Free space is probed after marching cubes and before the write: one line naming the mesh, exit 3, the
    old file untouched."""
    import shutil
    import sys
    from collections import namedtuple

    import neudon_core.mesh.runs as runs
    from neudon_cli.app import main
    from neudon_core.mesh.analytic import SphereSDF
    from neudon_core.scene.model import Normalization

    class _Scene:
        kind, frames = "object", []
        normalization = Normalization(center=np.zeros(3), scale=1.0)

    monkeypatch.setattr(runs, "load_run_field", lambda run_dir, device: (SphereSDF(0.6, device=device), _Scene()))
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "run.json").write_text('{"status": "done"}')
    (run / "checkpoints" / "last.pt").write_bytes(b"x")
    out = tmp_path / "m.ply"
    out.write_bytes(b"ply\ncomment neudon mesh old\nend_header\n")
    real = shutil.disk_usage
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: Usage(*real(p)[:2], 1000))
    monkeypatch.setattr(sys, "argv", ["neudon", "mesh", str(run), "--res", "32", "--block", "16", "-o", str(out)])
    with pytest.raises(SystemExit) as e:
        main()
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error")]  # (the progress bars above it)
    assert e.value.code == 3 and len(lines) == 1 and str(out) in lines[0] and "KiB" in lines[0], err
    assert "Traceback" not in err and out.read_bytes() == b"ply\ncomment neudon mesh old\nend_header\n"


# ---- a second adversarial walk (2026-12-17): ~390 cases, these broke the one-line promise ---------------------

@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.update(frames=json.loads("[" * 50000 + "]" * 50000)), "nested too deeply"),
    (lambda d: d.update(ply_file_path=5), "ply_file_path"),
    (lambda d: d.update(ply_file_path="../../outside.ply"), "leaves its folder"),
    (lambda d: d["frames"][1]["transform_matrix"][0].__setitem__(3, 10**400), "pose is not"),
    (lambda d: d["frames"][1]["transform_matrix"][0].__setitem__(3, 1e200), "implausibly large"),
    (lambda d: (d.pop("fl_x"), d.update(camera_angle_x=0.0)), "field of view"),
    (lambda d: d.update(fl_x=1e-300), "implausible focal length"),
    (lambda d: d.update(cx=1e300), "implausible principal point"),
    (lambda d: d["frames"][0].update(file_path="0\n.png"), "control characters"),
])
def test_transforms_edits_of_the_second_walk_are_one_line(tmp_path, monkeypatch, capsys, edit, needle):
    js = transforms(tmp_path / "ds")
    d = json.loads(js.read_text())
    if "nested" in needle:  # json.dumps itself recurses: write the deep list as text
        js.write_text(js.read_text().replace('"frames": [', '"frames": [' + "[" * 50000 + "]" * 50000 + ", ", 1))
    else:
        edit(d)
        js.write_text(json.dumps(d))
    before = snapshot(tmp_path)
    msg = one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert needle in msg and "\n" not in msg
    assert snapshot(tmp_path) == before and not (tmp_path / "s").exists()


def test_an_empty_depth_map_is_one_line(tmp_path, monkeypatch, capsys):
    js = transforms(tmp_path / "ds")
    d = json.loads(js.read_text())
    np.save(tmp_path / "ds" / "d.npy", np.zeros((0, 0), np.float32))
    for fr in d["frames"]:
        fr["depth_file_path"] = "d.npy"
    js.write_text(json.dumps(d))
    msg = one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "d.npy" in msg and "empty" in msg


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d["frames"][0].update(mask=5), '"mask" must be a file name'),
    (lambda d: d["frames"][0].update(depth=["a"]), '"depth" must be a file name'),
    (lambda d: d.update(gt_mesh=5), '"gt_mesh" must be a file name'),
    (lambda d: d.update(points=5), '"points" must be a file name'),
    (lambda d: d["frames"][0].update(width=float("inf")), "malformed scene"),
    (lambda d: d["frames"][0].update(fx=1e-300), "implausible focal length"),
    (lambda d: d["frames"][0]["c2w"][0].__setitem__(3, 1e300), "implausibly far out"),
    (lambda d: d["normalization"].update(center=[1e300, 0, 0]), "implausibly far out"),
])
def test_hand_edited_scene_files_of_the_second_walk_are_one_line(tiny_scene, tmp_path, monkeypatch, capsys, edit,
                                                                   needle):
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene, scene)
    d = json.loads((scene / "scene.json").read_text())
    edit(d)
    (scene / "scene.json").write_text(json.dumps(d))
    msg = one_line(run_cli(["fit", scene, "-o", tmp_path / "r", "-n", "2"], monkeypatch, capsys))
    assert "scene.json" in msg and needle in msg
    assert not (tmp_path / "r").exists()


def test_fit_refuses_a_nan_option_a_scene_folder_and_a_folder_of_other_files(tiny_scene, tmp_path, monkeypatch,
                                                                              capsys):
    before = snapshot(tiny_scene)
    args = ["-n", "2", "--eval", "none", "--no-tensorboard"]
    msg = one_line(run_cli(["fit", tiny_scene, "-o", tmp_path / "r", *args, "--set", "schedule.lr=nan"], monkeypatch, capsys))
    assert "schedule.lr must be a finite number" in msg
    assert "would hold the scene" in one_line(run_cli(["fit", tiny_scene, "-o", tiny_scene, *args], monkeypatch, capsys))
    assert "would hold the scene" in one_line(run_cli(["fit", tiny_scene, "-o", tiny_scene.parent, *args], monkeypatch, capsys))
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    assert "holds no neudon run" in one_line(run_cli(["fit", tiny_scene, "-o", user, *args], monkeypatch, capsys))
    assert snapshot(tiny_scene) == before and [p.name for p in user.iterdir()] == ["notes.txt"]


def test_a_damaged_log_line_does_not_stop_a_resume(tiny_scene, tmp_path, monkeypatch, capsys):
    run = tmp_path / "r"
    args = ["--eval", "none", "--no-tensorboard"]
    assert run_cli(["fit", tiny_scene, "-o", run, "-n", "4", *args], monkeypatch, capsys)[0] == 0
    with open(run / "log.jsonl", "ab") as fh:
        fh.write(b"\xff{not json\n[1, 2]\n")
    rc, err = run_cli(["fit", tiny_scene, "-o", run, "--resume", "-n", "6"], monkeypatch, capsys)
    assert rc == 0 and "Traceback" not in err, err
    recs = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert all(isinstance(r, dict) for r in recs) and recs[-1]["step"] == 6


def test_eval_reads_an_ascii_ply_and_refuses_an_absurd_density(tmp_path, monkeypatch, capsys):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2)
    mesh.export(tmp_path / "mesh.ply")
    mesh.export(tmp_path / "ref.ply", encoding="ascii")
    rc, out = run_cli(["eval", tmp_path / "mesh.ply", "--gt", tmp_path / "ref.ply", "--no-ply", "-o", tmp_path / "ev"],
                      monkeypatch, capsys, stdout=True)
    assert rc == 0 and json.loads((tmp_path / "ev" / "metrics.json").read_text())["geometry"]["f1"] > 0.99
    rc, err = run_cli(["eval", tmp_path / "mesh.ply", "--gt", tmp_path / "ref.ply", "--density", "1e30",
                       "-o", tmp_path / "ev2"], monkeypatch, capsys)
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]  # after the threshold's info line
    assert rc == 2 and len(errors) == 1 and "lower --density" in errors[0] and "Traceback" not in err


def test_prepare_options_and_a_dangling_output_link_are_one_line(tmp_path, monkeypatch, capsys):
    js = transforms(tmp_path / "ds")
    assert "--min-registered" in one_line(run_cli(["prepare", tmp_path / "ds", "-o", tmp_path / "s", "--min-registered",
                                                   "nan"], monkeypatch, capsys))
    assert "--radius" in one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s", "--radius",
                                           "1e-300"], monkeypatch, capsys))
    (tmp_path / "link").symlink_to(tmp_path / "nowhere" / "x")
    msg = one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "link"], monkeypatch, capsys))
    assert "link" in msg and ".neudon-stage" not in msg


def test_a_failure_inside_a_staged_scene_names_the_output_folder(tmp_path, monkeypatch, capsys):
    js = transforms(tmp_path / "ds")
    d = json.loads(js.read_text())
    for fr in d["frames"]:
        fr["split"] = "test"  # every frame held out: found when the staged scene is validated
    js.write_text(json.dumps(d))
    msg = one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert ".neudon-stage" not in msg and str(tmp_path / "s") in msg


def test_a_bug_is_one_line_with_where_it_happened(tmp_path, monkeypatch, capsys):
    import neudon_core.scene.formats as readers

    def broken(*a, **k):
        return 1 / 0

    monkeypatch.setattr(readers, "read_scene", broken)
    js = transforms(tmp_path / "ds")
    msg = one_line(run_cli(["prepare", "--from", "transforms", js, "-o", tmp_path / "s"], monkeypatch, capsys), code=70)
    assert "internal error (ZeroDivisionError" in msg and " at prepare.py:" in msg and "NEUDON_TRACEBACK" in msg


def test_image_names_that_are_not_utf8_are_refused_before_sfm(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "photos"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        name = os.fsdecode(b"\xff%d.png" % i) if i == 2 else f"{i}.png"
        ok, buf = cv2.imencode(".png", rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        (folder / name).write_bytes(buf.tobytes())
    msg = one_line(run_cli(["prepare", folder, "-o", tmp_path / "s"], monkeypatch, capsys))
    assert "not valid UTF-8" in msg and "\\udcff2.png" in msg
