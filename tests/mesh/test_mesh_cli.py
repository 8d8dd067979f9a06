"""`neudon mesh` on the command line: outputs, and one-line errors with exit code 2 for bad input."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import trimesh

from neudon_core.mesh.analytic import SphereSDF
from neudon_core.scene.model import Normalization


@pytest.fixture
def neudon(monkeypatch, capsys):
    """Run the CLI entry point in-process; -> (exit code, stderr)."""
    from neudon_cli.app import main

    def run(*args):
        monkeypatch.setattr(sys, "argv", ["neudon", *map(str, args)])
        code = 0
        try:
            main()
        except SystemExit as e:
            code = e.code
        return code, capsys.readouterr().err

    return run


def one_line_error(p) -> str:
    code, err = p
    assert code == 2, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def make_run(tmp_path, checkpoint=True):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"status": "done"}))
    if checkpoint:
        (run / "checkpoints" / "last.pt").write_bytes(b"placeholder")
    return run


def test_missing_run_folder(tmp_path, neudon):
    msg = one_line_error(neudon("mesh", tmp_path / "nope", "--res", "16"))
    assert "nope" in msg and "does not exist" in msg


def test_run_without_checkpoint(tmp_path, neudon):
    run = make_run(tmp_path, checkpoint=False)
    msg = one_line_error(neudon("mesh", run, "--res", "16"))
    assert "no checkpoint" in msg and str(run) in msg


@pytest.mark.parametrize("res", ["abc", "0", "-4", "2.5", ""])
def test_resolution_must_be_a_positive_integer(tmp_path, res, neudon):
    run = make_run(tmp_path)
    msg = one_line_error(neudon("mesh", run, "--res", res))
    assert "--res must be a positive integer" in msg


@pytest.mark.parametrize("bounds", ["1,2,3", "a,b,c,d,e,f", "0,0,0,-1,1,1"])
def test_bad_bounds(tmp_path, bounds, neudon):
    msg = one_line_error(neudon("mesh", make_run(tmp_path), "--bounds", bounds))
    assert "--bounds" in msg


class _Scene:
    normalization = Normalization(center=np.array([10.0, 0.0, -5.0]), scale=0.5)


def _fake_loader(monkeypatch):
    """Stand in for the trained-run loader: an exact sphere with a known normalisation."""
    import neudon_core.mesh.runs as runs

    monkeypatch.setattr(runs, "load_run_field", lambda run_dir, device: (SphereSDF(0.6, device=device), _Scene()))


def test_mesh_run_writes_world_frame_ply(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from neudon_cli.app import app

    _fake_loader(monkeypatch)
    run = make_run(tmp_path)
    res = CliRunner().invoke(app, ["mesh", str(run), "--res", "45", "--block", "16"])
    assert res.exit_code == 0, res.output
    m = trimesh.load(run / "mesh.ply", process=False)  # default output RUN/mesh.ply
    r = np.linalg.norm(m.vertices - _Scene.normalization.center, axis=1)
    np.testing.assert_allclose(r, 0.6 / 0.5, atol=0.01)  # radius 0.6 normalised = 1.2 world units
    assert m.is_watertight
    assert "sdf_variance" in m.metadata["_ply_raw"]["vertex"]["data"].dtype.names


def test_bounds_without_surface_in_cli(tmp_path, monkeypatch, capsys):
    from neudon_cli.app import main

    _fake_loader(monkeypatch)
    run = make_run(tmp_path)
    monkeypatch.setattr(sys, "argv", ["neudon", "mesh", str(run), "--res", "16", "--bounds", "0.7,0.7,0.7,1,1,1", "-o", str(tmp_path / "m.ply")])
    with pytest.raises(SystemExit) as e:
        main()
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "no surface inside the bounds" in err and str(run) in err
    assert not (tmp_path / "m.ply").exists()  # a clear message, not an empty file


def test_help_lists_the_mesh_options():
    """The real entry point (a subprocess once) parses and shows the options of the issue."""
    import subprocess

    p = subprocess.run([sys.executable, "-m", "neudon_cli.app", "mesh", "--help"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0
    for opt in ("--res", "--block", "--bounds", "--keep-largest", "--no-colors", "--no-uncertainty", "--output"):
        assert opt in p.stdout


def test_mesh_output_is_a_ply_and_foreign_files_are_not_overwritten(tmp_path, neudon):
    run = make_run(tmp_path)
    assert ".ply" in one_line_error(neudon("mesh", run, "--res", "16", "-o", tmp_path / "notes.txt"))
    assert ".ply" in one_line_error(neudon("mesh", run, "--res", "16", "-o", tmp_path / "points.xyz"))
    (tmp_path / "theirs.ply").write_bytes(b"ply\nformat ascii 1.0\ncomment from elsewhere\nend_header\n")
    msg = one_line_error(neudon("mesh", run, "--res", "16", "-o", tmp_path / "theirs.ply"))
    assert "not written by neudon mesh" in msg and "--force" in msg
    assert (tmp_path / "theirs.ply").read_bytes().startswith(b"ply\nformat ascii")


def test_mesh_exports_by_suffix_and_decimates(tmp_path, monkeypatch, neudon):
    _fake_loader(monkeypatch)
    run = make_run(tmp_path)
    assert neudon("mesh", run, "--res", "45", "--block", "16")[0] == 0
    ply = trimesh.load(run / "mesh.ply", process=False)
    import open3d as o3d

    assert len(o3d.io.read_triangle_mesh(str(run / "mesh.ply")).triangles) == len(ply.faces)
    for ext in ("obj", "glb", "off", "stl"):
        out = tmp_path / f"m.{ext}"
        assert neudon("mesh", run, "--res", "45", "--block", "16", "-o", out)[0] == 0
        m = trimesh.load(out, force="mesh", process=False)
        assert len(m.faces) == len(ply.faces)
        if ext == "obj":  # open3d reads it too, with the same counts
            import open3d as o3d

            om = o3d.io.read_triangle_mesh(str(out))
            assert len(om.triangles) == len(ply.faces) and len(om.vertices) == len(ply.vertices)
        u = np.unique(np.round(m.vertices, 4), axis=0)  # STL stores three vertices per face
        assert len(u) == len(ply.vertices) and np.abs(u - np.unique(np.round(ply.vertices, 4), axis=0)).max() < 2e-4
    assert neudon("mesh", run, "--res", "45", "--block", "16", "-o", tmp_path / "m.obj")[0] == 0  # ours: replaced
    code, err = neudon("mesh", run, "--res", "45", "--block", "16", "--simplify", "500", "-o", tmp_path / "small.ply")
    assert code == 0, err
    small = trimesh.load(tmp_path / "small.ply", process=False)
    assert abs(len(small.faces) - 500) <= 5 and "sdf_variance" in small.metadata["_ply_raw"]["vertex"]["data"].dtype.names
    r = np.linalg.norm(small.vertices - _Scene.normalization.center, axis=1)
    assert np.abs(r - 1.2).max() < 0.05  # still the sphere


def _texture_vs_vertex_colours(textured, ply) -> float:
    """Mean |texture colour - vertex colour| at random points of every face (both interpolated there)."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    f = textured.faces
    b = rng.dirichlet([1.0, 1.0, 1.0], len(f))
    uv = (b[:, :, None] * textured.visual.uv[f]).sum(1)
    mat = textured.visual.material  # OBJ: SimpleMaterial.image; GLB: PBRMaterial.baseColorTexture
    image = getattr(mat, "image", None) or mat.baseColorTexture
    tex = trimesh.visual.uv_to_color(uv, image)[:, :3] / 255.0
    near = cKDTree(ply.vertices).query(textured.vertices)[1]  # atlas vertices copy mesh vertices (seams twice)
    vc = ply.visual.vertex_colors[near, :3] / 255.0
    return float(np.abs(tex - (b[:, :, None] * vc[f]).sum(1)).mean())


def test_textured_export_matches_the_vertex_colours(tmp_path, monkeypatch, neudon):
    _fake_loader(monkeypatch)
    run = make_run(tmp_path)
    assert neudon("mesh", run, "--res", "45", "--block", "16")[0] == 0
    ply = trimesh.load(run / "mesh.ply", process=False)
    out = tmp_path / "tex.obj"
    code, err = neudon("mesh", run, "--res", "45", "--block", "16", "--textured", "--texture-size", "512", "-o", out)
    assert code == 0, err
    assert (tmp_path / "tex.mtl").is_file() and (tmp_path / "tex.png").is_file()
    assert "map_Kd tex.png" in (tmp_path / "tex.mtl").read_text()
    m = trimesh.load(out, process=False)
    assert isinstance(m.visual, trimesh.visual.TextureVisuals) and len(m.faces) == len(ply.faces)
    diff = _texture_vs_vertex_colours(m, ply)
    print(f"textured OBJ vs vertex colours: mean abs difference {diff:.4f}")
    assert diff < 0.05
    glb = trimesh.load(tmp_path / "tex.glb", force="mesh", process=False) if neudon(
        "mesh", run, "--res", "45", "--block", "16", "--textured", "--texture-size", "256", "-o", tmp_path / "tex.glb")[0] == 0 else None
    assert glb is not None and len(glb.faces) == len(ply.faces) and _texture_vs_vertex_colours(glb, ply) < 0.05
    assert neudon("mesh", run, "--res", "45", "--block", "16", "--textured", "-o", out)[0] == 0  # ours: replaced


def test_textured_export_refuses_ply_and_foreign_side_files(tmp_path, monkeypatch, neudon):
    _fake_loader(monkeypatch)
    run = make_run(tmp_path)
    assert ".obj" in one_line_error(neudon("mesh", run, "--res", "16", "--textured", "-o", tmp_path / "m.ply"))
    (tmp_path / "m.png").write_bytes(b"their picture")
    msg = one_line_error(neudon("mesh", run, "--res", "16", "--textured", "-o", tmp_path / "m.obj"))
    assert "m.png" in msg and "--force" in msg
    assert (tmp_path / "m.png").read_bytes() == b"their picture" and not (tmp_path / "m.obj").exists()
