"""Narrow-band marching cubes against dense marching cubes of the same grid, on exact analytic SDFs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from neudon_core.errors import ConfigError
from neudon_core.mesh import CallableField, NoSurfaceError, extract_mesh
from neudon_core.mesh.analytic import BoxSDF, SphereSDF, TorusSDF


def dense_reference(field, res: int, lo=-1.0, hi=1.0):
    """Plain scikit-image marching cubes on the full (res+1)^3 sample grid (independent of our blocking)."""
    g = np.linspace(lo, hi, res + 1)
    vals = np.empty((res + 1,) * 3, dtype=np.float32)
    with torch.no_grad():
        for i in range(res + 1):  # one slab at a time keeps memory small
            X = np.stack(np.meshgrid(g[i : i + 1], g, g, indexing="ij"), -1).reshape(-1, 3)
            vals[i] = field.sdf(torch.from_numpy(X).float()).numpy().reshape(res + 1, res + 1)
    v, f, _, _ = marching_cubes(vals, 0.0)
    return lo + v.astype(np.float64) * (hi - lo) / res, f


def chamfer_voxels(a: np.ndarray, b: np.ndarray, h: float) -> tuple[float, float]:
    d_ab = cKDTree(b).query(a)[0]
    d_ba = cKDTree(a).query(b)[0]
    return 0.5 * (d_ab.mean() + d_ba.mean()) / h, max(d_ab.max(), d_ba.max()) / h


# the box's faces at x = +-0.5 lie exactly on grid planes and on block seams (SDF samples exactly 0)
FIELDS = {"sphere": SphereSDF(0.6123), "torus": TorusSDF(0.55, 0.22), "box": BoxSDF((0.5, 0.35, 0.4))}


@pytest.mark.parametrize("name", list(FIELDS))
def test_narrow_band_equals_dense_and_is_watertight(name):
    field, res, block = FIELDS[name], 256, 64
    h = 2.0 / res
    r = extract_mesh(field, res=res, block=block, colors=False, uncertainty=False, progress=False)
    v_ref, f_ref = dense_reference(field, res)
    cd, dmax = chamfer_voxels(r.vertices, v_ref, h)
    assert cd < 1e-3, f"{name}: Chamfer {cd} voxel"
    assert dmax < 1e-3, f"{name}: max distance {dmax} voxel"
    # every vertex within half a voxel of the true surface (exact SDF: |f| is the distance)
    with torch.no_grad():
        d = field.sdf(torch.from_numpy(r.vertices).float()).abs().numpy()
    assert d.max() < 0.5 * h
    # closed surface -> watertight, outward, no duplicate vertices across block seams
    m = trimesh.Trimesh(r.vertices, r.faces, process=False)
    assert m.is_watertight
    assert m.volume > 0
    assert len(np.unique(r.vertices, axis=0)) == len(r.vertices)
    assert r.stats["blocks_with_surface"] > 1  # seams were really crossed
    assert r.stats["mode"] == "narrow-band" and r.stats["coarse_cell"] >= 4
    assert r.stats["sdf_samples"] < 0.25 * r.stats["dense_samples"]


@pytest.mark.parametrize("res,block,mode", [(101, 32, "narrow-band"), (37, 128, "narrow-band"), (64, 7, "dense"), (1, 128, "dense")])
def test_any_positive_resolution_and_block(res, block, mode):
    # res 1 is a single cell: a sphere around one of its corners cuts it (an open patch)
    field = SphereSDF(0.55, center=(0.03, -0.02, 0.01)) if res > 1 else SphereSDF(1.0, center=(-1, -1, -1))
    # coarse_cells=8 lets these small grids use the hierarchy; an odd block has no coarse level (dense)
    r = extract_mesh(field, res=res, block=block, colors=False, uncertainty=False, progress=False, coarse_cells=8)
    assert r.stats["mode"] == mode
    v_ref, _ = dense_reference(field, res)
    cd, dmax = chamfer_voxels(r.vertices, v_ref, 2.0 / res)
    assert dmax < 1e-3
    assert len(r.vertices) == len(v_ref)
    assert trimesh.Trimesh(r.vertices, r.faces, process=False).is_watertight == (res > 1)


def test_dense_mode_matches_narrow_band():
    field = TorusSDF()
    a = extract_mesh(field, res=64, block=16, colors=False, uncertainty=False, progress=False, coarse_cells=8)
    b = extract_mesh(field, res=64, block=16, colors=False, uncertainty=False, progress=False, dense=True)
    assert (a.stats["mode"], b.stats["mode"]) == ("narrow-band", "dense")
    assert b.stats["sdf_samples"] >= 65**3
    assert a.stats["sdf_samples"] < b.stats["sdf_samples"]
    assert len(a.vertices) == len(b.vertices) and len(a.faces) == len(b.faces)
    assert chamfer_voxels(a.vertices, b.vertices, 2 / 64)[1] < 1e-4


def test_keep_largest_is_global_not_per_block():
    big, small = SphereSDF(0.5, center=(-0.3, 0, 0)), SphereSDF(0.15, center=(0.7, 0.5, 0.5))
    both = CallableField(lambda x: torch.minimum(big.sdf(x), small.sdf(x)))
    kw = dict(res=96, block=16, colors=False, uncertainty=False, progress=False, coarse_cells=8)
    r_all = extract_mesh(both, **kw)
    r = extract_mesh(both, keep_largest=True, **kw)
    assert r.stats["faces"] < r_all.stats["faces"]
    # the big sphere spans many blocks and survives whole; the small one is gone
    assert np.abs(np.linalg.norm(r.vertices - [-0.3, 0, 0], axis=1) - 0.5).max() < 0.02
    assert trimesh.Trimesh(r.vertices, r.faces, process=False).is_watertight
    assert r.faces.max() == len(r.vertices) - 1


def test_bounds_without_surface_raise_a_clear_error():
    with pytest.raises(NoSurfaceError, match="no surface inside the bounds.*positive everywhere"):
        extract_mesh(SphereSDF(0.3), res=32, bounds=((0.5, 0.5, 0.5), (1, 1, 1)), colors=False, uncertainty=False, progress=False)
    with pytest.raises(NoSurfaceError, match="negative everywhere"):
        extract_mesh(SphereSDF(0.9), res=32, bounds=((-0.2, -0.2, -0.2), (0.2, 0.2, 0.2)), colors=False, uncertainty=False, progress=False)


@pytest.mark.parametrize("kw", [{"res": 0}, {"res": -3}, {"res": 2.5}, {"block": 0}, {"margin": 0.5}, {"bounds": ((0, 0, 0), (1, -1, 1))}])
def test_bad_options(kw):
    args = dict(res=16, colors=False, uncertainty=False, progress=False) | kw
    with pytest.raises(ConfigError):
        extract_mesh(SphereSDF(), **args)


def test_colors_need_a_surface_field():
    f = CallableField(lambda x: x.norm(dim=-1) - 0.5)
    with pytest.raises(ConfigError, match="colors=False"):
        extract_mesh(f, res=16, progress=False)


def test_vertex_attributes_come_from_the_field():
    field = SphereSDF(0.6)
    r = extract_mesh(field, res=48, block=16, progress=False, coarse_cells=8)
    n = r.vertices / np.linalg.norm(r.vertices, axis=1, keepdims=True)
    # colour = 0.5 + 0.5 * normal of the analytic field, quantised to uint8
    assert np.abs(r.colors.astype(np.float64) / 255 - (0.5 + 0.5 * n)).max() < 0.01
    expect = 1e-3 * (1 + r.vertices[:, 0]) ** 2 + 1e-5
    np.testing.assert_allclose(r.variance, expect, rtol=1e-4)


def test_a_resolution_too_large_for_memory_is_refused_before_work(monkeypatch):
    from neudon_core import memory

    monkeypatch.setattr(memory, "available_bytes", lambda: 2**30)
    with pytest.raises(ConfigError, match=r"--res 100000: the coarse pass .* needs about .* GiB, 1.0 GiB are available"):
        extract_mesh(SphereSDF(0.5), res=100_000, colors=False, uncertainty=False, progress=False)
    with pytest.raises(ConfigError, match=r"--res 4096: a mesh of about \d+M vertices needs"):
        extract_mesh(SphereSDF(0.5), res=4096, colors=False, uncertainty=False, progress=False)


def test_samples_a_hair_off_zero_keep_the_mesh_manifold():
    """A trained SDF's float32 samples can sit ~1e-9 from zero: the vertices of every edge crossing there then
    fall within float32 resolution of the grid point, and merging them made non-manifold edges and duplicate
    faces (a room at 512^3; `neudon eval` refuses such a mesh)."""
    from neudon_core.evaluate.surfaces import count_non_manifold_edges

    res = 96
    q = 0.37 * 2.0 / res

    def f(x):
        g = torch.round((x.norm(dim=-1) - 0.61 + 0.05 * torch.sin(9 * x[:, 0]) * torch.sin(7 * x[:, 1])) / q) * q
        side = torch.sign(torch.sin(1e3 * (3.1 * x[:, 0] + 1.7 * x[:, 1] + 2.3 * x[:, 2])))
        return torch.where(g == 0, 1e-9 * side, g)  # plateaus of zeros, each a hair to either side

    r = extract_mesh(CallableField(f), res=res, block=32, colors=False, uncertainty=False, progress=False)
    assert len(r.faces) > 10_000
    assert count_non_manifold_edges(r.faces) == 0
    assert len(np.unique(np.sort(r.faces, 1), axis=0)) == len(r.faces)  # no face twice
    assert trimesh.Trimesh(r.vertices, r.faces, process=False).is_watertight
