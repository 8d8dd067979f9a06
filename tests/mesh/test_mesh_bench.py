"""The bench's neural stand-in is a SurfaceField the mesher handles; the bench itself runs end to end."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neudon_core.bench.mesh import HashGridSDF, MeshBenchConfig, run_mesh_bench
from neudon_core.fields.surface import SurfaceField
from neudon_core.mesh import extract_mesh


def test_standin_is_a_surface_field_and_meshes_like_dense():
    net = HashGridSDF(levels=4, log2_table=12, finest=64, width=16).eval()
    with torch.no_grad():  # random, non-SDF-like table: a bumpy, not 1-Lipschitz surface near |x| = 0.5
        net.grid.table.uniform_(-0.5, 0.5)
        net.out.weight.uniform_(-0.05, 0.05)
    assert isinstance(net, SurfaceField)
    a = extract_mesh(net, res=48, block=16, progress=False, coarse_cells=8)
    assert a.stats["mode"] == "narrow-band"
    b = extract_mesh(net, res=48, block=16, progress=False, dense=True, colors=False, uncertainty=False)
    assert len(a.faces) == len(b.faces) and len(a.vertices) == len(b.vertices)
    assert a.colors.dtype == np.uint8 and (a.variance > 0).all()


@pytest.mark.e2e
def test_bench_runs_on_an_analytic_field(tmp_path):
    rep = run_mesh_bench(MeshBenchConfig(field="sphere", res=96, compare_res=48, block=32), progress=False)
    assert rep["high"]["narrow"]["vertices"] > 0 and rep["high"]["narrow"]["peak_rss_mb"] > 0
    # dense blockwise: every block evaluates its own (cells + 1)^3 samples, seams included (blocks of 32 + 16)
    assert rep["compare"]["dense"]["sdf_samples"] == (33 + 17) ** 3
    assert rep["compare"]["agreement"]["max_voxels"] < 1e-3
    assert rep["speedup_vs_dense"] > 0
