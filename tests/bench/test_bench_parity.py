"""`neudon bench parity`: the torch path (what CUDA runs) computes what the CPU kernels do, and the check sees
a difference when there is one."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from helpers import run_cli


def test_same_draws_repeats_the_numbers_on_any_device():
    from neudon_core.bench.parity import same_draws

    def draws(device):
        return [torch.rand(3, 2, device=device), torch.randn(4, device=device), torch.randint(10, (5,), device=device),
                torch.randperm(6, device=device), torch.rand_like(torch.zeros(2, dtype=torch.float64))]

    with same_draws(7):
        a = draws("cpu")
    with same_draws(7):
        b = draws(None)
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    assert a[0].shape == (3, 2) and a[4].dtype == torch.float64
    with same_draws(8):
        c = draws("cpu")
    assert not torch.equal(a[1], c[1])
    g = torch.Generator().manual_seed(3)
    with same_draws(7):
        own = torch.rand(4, generator=g)  # a caller's own generator is left alone
    assert torch.equal(own, torch.rand(4, generator=torch.Generator().manual_seed(3)))
    assert torch.rand is not None and torch.rand.__module__ == "torch"  # restored


def test_the_torch_path_matches_the_cpu_kernels(tiny_scene):
    from neudon_core.bench.parity import check_parity
    from neudon_core.fields import hashgrid_cpu

    if not hashgrid_cpu.ready():
        pytest.skip("numba kernels unavailable here: both sides would be the torch path")
    r = check_parity(tiny_scene, "neudonatello", "cpu", torch.device("cpu"), warm=3, mesh_res=32)
    names = [c.what for c in r.checks]
    assert r.target.startswith("cpu, torch path") and r.reference == "cpu, numba kernels"
    assert "stage 1: nll" in names  # the NLL is a stage-1 term
    for stage in (1, 2):
        assert f"stage {stage}: grad fg" in names and f"stage {stage}: loss" in names
    assert any(n.startswith("render") for n in names) and any(n.startswith("mesh at") for n in names)
    assert "mesh: vertex colours, largest difference" in names and "mesh: vertex SDF variance" in names
    assert r.ok, [c for c in r.checks if not c.ok]


def test_the_torch_path_matches_the_cpu_kernels_in_a_room(tmp_path_factory):
    """The indoor paths too: the box start, the room's background, the finer tier."""
    from neudon_core.bench.parity import check_parity
    from neudon_core.fields import hashgrid_cpu
    from neudon_core.synthetic.scenes import generate_scene

    if not hashgrid_cpu.ready():
        pytest.skip("numba kernels unavailable here")
    room = tmp_path_factory.mktemp("room") / "scene"
    generate_scene(room, kind="room", n_views=6, width=32, height=24, spp=1, progress=False, test_every=3)
    r = check_parity(room, "neudonatello", "cpu", torch.device("cpu"), warm=3, mesh_res=32)
    assert r.ok, [c for c in r.checks if not c.ok]
    assert sum(c.what.startswith("stage 2: grad") for c in r.checks) >= 2


def test_parity_sees_a_wrong_torch_path(tiny_scene, monkeypatch):
    """The table 3 % off on the torch path only: the tables' gradients say so (3 % relative, per tensor)."""
    from neudon_core.bench.parity import check_parity
    from neudon_core.fields import encoding, hashgrid_cpu

    if not hashgrid_cpu.ready():
        pytest.skip("numba kernels unavailable here")
    table_in = encoding.HashGrid._table_in

    def off(self):
        t = table_in(self)
        return t if hashgrid_cpu.AVAILABLE else t * 1.03

    monkeypatch.setattr(encoding.HashGrid, "_table_in", off)
    r = check_parity(tiny_scene, "baseline", "cpu", torch.device("cpu"), warm=2, mesh_res=32)
    bad = {c.what for c in r.checks if not c.ok}
    assert not r.ok
    assert {"stage 1: grad fg", "stage 1: grad prop", "stage 2: grad fg"} <= bad
    worst = next(c for c in r.checks if c.what == "stage 1: grad fg")
    assert 0.02 < worst.value < 0.04


def _scene_for_device(request) -> Path:
    """A device machine may lack open3d (the synthetic renderer): NEUDON_PARITY_SCENE names a prepared scene."""
    env = os.environ.get("NEUDON_PARITY_SCENE")
    return Path(env) if env else request.getfixturevalue("tiny_scene")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("preset", ["baseline", "neudonatello"])
def test_cuda_matches_the_cpu_reference(request, preset):
    from neudon_core.bench.parity import check_parity

    r = check_parity(_scene_for_device(request), preset, "cpu", torch.device("cuda"), warm=5, mesh_res=64)
    assert r.ok, [c for c in r.checks if not c.ok]


def test_bench_parity_cli(tiny_scene, tmp_path, monkeypatch, capsys):
    out = tmp_path / "parity.json"
    code, text = run_cli(["bench", "parity", "--scene", tiny_scene, "--presets", "baseline", "--warm", "1",
                          "--mesh-res", "16", "--device", "cpu", "-o", out], monkeypatch, capsys, stdout=True)
    assert code == 0, text
    res = json.loads(out.read_text())
    assert res["ok"] and res["runs"][0]["preset"] == "baseline" and res["runs"][0]["checks"]
    assert "cpu, torch path with CUDA's ops against cpu, numba kernels" in text
    code, err = run_cli(["bench", "parity", "--scene", tiny_scene, "--warm", "-1", "-o", out], monkeypatch, capsys)
    assert code != 0 and "--warm" in err and "Traceback" not in err
