"""Geometry metrics and the sparsification analysis on surfaces with known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from neudon_core.errors import InputError
from neudon_core.evaluate.metrics import evaluate_points, evaluate_surfaces, metrics_from_distances
from neudon_core.evaluate.report import write_report
from neudon_core.evaluate.sparsification import distances_to_surface, sparsification, sparsification_curves
from neudon_core.evaluate.surfaces import Surface, check_surface, load_surface, sample_points


def square(z: float = 0.0, x1: float = 1.0, n: int = 20) -> Surface:
    """A flat square [0, x1] x [0, 1] at height z, as a triangulated grid."""
    xs, ys = np.meshgrid(np.linspace(0, x1, n + 1), np.linspace(0, 1, n + 1), indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return Surface(v, f)


def sphere(r: float = 0.5, subdiv: int = 4) -> Surface:
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=r)
    return Surface(np.asarray(m.vertices), np.asarray(m.faces))


def test_identical_surfaces_are_perfect():
    s = sphere()
    m = evaluate_surfaces(s, s, threshold=0.001, n_points=20_000, seed=3)
    assert m.precision == m.recall == m.f1 == 1.0
    assert m.chamfer == 0.0 and m.acc == 0.0 and m.comp == 0.0
    assert np.all(m.curves.f1 == 1.0)


def test_sampling_is_uniform_by_area_and_seeded():
    s = square(x1=2.0)
    a = sample_points(s, 40_000, seed=1)
    assert np.array_equal(a, sample_points(s, 40_000, seed=1))
    assert not np.array_equal(a, sample_points(s, 40_000, seed=2))
    # Uniform by area: the left and right halves of a 2x1 rectangle get the same share.
    assert abs((a[:, 0] < 1.0).mean() - 0.5) < 0.01
    # Density: points per unit area.
    assert len(sample_points(s, density=1000)) == 2000


@pytest.mark.parametrize("d", [0.02, 0.05])
def test_parallel_planes(d):
    a, b = square(0.0), square(d)
    m = evaluate_surfaces(a, b, threshold=0.9 * d, n_points=100_000, extra_thresholds=[1.1 * d])
    assert m.acc == pytest.approx(d, rel=0.01)
    assert m.comp == pytest.approx(d, rel=0.01)
    assert m.chamfer == pytest.approx(d, rel=0.01)
    below, above = m.at
    assert below.threshold < d < above.threshold
    assert below.f1 == 0.0 and below.precision == 0.0 and below.recall == 0.0
    assert above.f1 == 1.0


def test_half_coverage_gives_half_recall():
    gt, half = square(0.0, 1.0), square(0.0, 0.5)
    m = evaluate_surfaces(half, gt, threshold=0.01, n_points=100_000)
    assert m.precision == pytest.approx(1.0, abs=1e-3)
    assert m.recall == pytest.approx(0.5, abs=0.02)
    assert m.f1 == pytest.approx(2 * 0.5 / 1.5, abs=0.02)


def test_curves_are_monotone_and_match_point_values():
    rng = np.random.default_rng(0)
    dp, dg = rng.exponential(0.01, 5000), rng.exponential(0.02, 4000)
    m = metrics_from_distances(dp, dg, 0.01)
    assert np.all(np.diff(m.curves.precision) >= 0) and np.all(np.diff(m.curves.recall) >= 0)
    assert m.precision == pytest.approx((dp < 0.01).mean())
    assert m.recall == pytest.approx((dg < 0.01).mean())
    i = np.argmin(np.abs(m.curves.thresholds - 0.01))
    assert m.curves.f1[i] == pytest.approx(m.f1)


@pytest.mark.parametrize("t", [0.0, -1.0, float("nan")])
def test_threshold_must_be_positive(t):
    s = sphere(subdiv=2)
    with pytest.raises(InputError, match="threshold"):
        evaluate_surfaces(s, s, threshold=t, n_points=100)


def test_far_apart_frames_warn(capsys):
    s = sphere(subdiv=2)
    pts = sample_points(s, 2000)
    m = evaluate_points(pts + np.array([10.0, 0, 0]), pts, threshold=0.01)
    assert "different frames" in m.info.get("warning", "")
    assert "alignment is likely wrong" in capsys.readouterr().err
    m = evaluate_points(pts + 0.001, pts, threshold=0.01)
    assert "warning" not in m.info


def test_a_reference_in_other_units_warns(capsys):
    """A room whose origin is on its floor, against its reference in millimetres: the floors coincide, so
    the distances alone look like a poor reconstruction, not like another frame."""
    room = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    room.apply_translation((0.0, 0.0, 1.0))
    pts = sample_points(Surface(np.asarray(room.vertices), np.asarray(room.faces)), 4000)
    m = evaluate_points(pts, pts * 1000.0, threshold=10.0)  # silent before the size check
    assert "0.001x the size of the ground truth" in m.info.get("warning", ""), m.info
    assert "different frames or units" in capsys.readouterr().err
    half = pts[pts[:, 0] > 0]  # half a room is a partial reconstruction, not another frame
    assert "warning" not in evaluate_points(half, pts, threshold=0.01).info


def test_bad_meshes_rejected(tmp_path):
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty.ply.*empty"):
        load_surface(empty)
    with pytest.raises(InputError, match="missing"):
        load_surface(tmp_path / "nope.ply")
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a mesh")
    with pytest.raises(InputError, match="garbage.ply"):
        load_surface(garbage)
    with pytest.raises(InputError, match="no vertices"):
        check_surface(Surface(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)))
    # Three triangles on one edge: non-manifold.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], dtype=float)
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    with pytest.raises(InputError, match="non-manifold"):
        check_surface(Surface(v, f), "mesh")
    check_surface(Surface(v, f), "mesh", allow_non_manifold=True)  # warns only
    with pytest.raises(InputError, match="zero surface area"):
        check_surface(Surface(v, np.array([[0, 0, 1]])), "mesh")


def test_reads_sdf_variance_from_binary_ply(tmp_path):
    m = trimesh.creation.icosphere(2)
    n = len(m.vertices)
    var = np.linspace(0, 1, n).astype(np.float32)
    dt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("sdf_variance", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vert = np.zeros(n, dtype=dt)
    vert["x"], vert["y"], vert["z"] = m.vertices.T
    vert["sdf_variance"] = var
    face = np.zeros(len(m.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, m.faces
    hdr = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property float sdf_variance\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(m.faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    p = tmp_path / "mesh.ply"
    p.write_bytes(hdr.encode() + vert.tobytes() + face.tobytes())
    s = check_surface(load_surface(p))
    assert s.is_mesh and len(s.faces) == len(m.faces)
    np.testing.assert_allclose(s.vertex_props["sdf_variance"], var)
    np.testing.assert_allclose(s.vertices, m.vertices, atol=1e-6)


def test_ause_zero_for_perfect_uncertainty_and_random_for_noise():
    rng = np.random.default_rng(0)
    err = rng.gamma(2.0, 0.01, 20_000)
    perfect = sparsification_curves(err, err)
    assert perfect.ause == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(perfect.uncertainty, perfect.oracle)
    assert perfect.uncertainty[0] == pytest.approx(1.0)  # normalised curves start at 1
    monotone = sparsification_curves(err, np.exp(err))  # any monotone map ranks the same
    assert monotone.ause == pytest.approx(0.0, abs=1e-12)
    noise = sparsification_curves(err, rng.random(len(err)))
    assert noise.ause_random > 0.2
    assert noise.ause == pytest.approx(noise.ause_random, abs=0.03)
    inverted = sparsification_curves(err, -err)  # worst possible ranking
    assert inverted.ause > noise.ause + 0.2
    partial = sparsification_curves(err, err + rng.normal(0, 0.01, len(err)))
    assert 0.0 < partial.ause < noise.ause


def test_sparsification_on_mesh_gt_uses_surface_distance():
    gt = sphere(0.5, subdiv=5)
    rng = np.random.default_rng(1)
    dirs = rng.normal(size=(3000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    offs = rng.uniform(0.0, 0.05, 3000)
    verts = dirs * (0.5 + offs)[:, None]
    d = distances_to_surface(verts, gt)
    np.testing.assert_allclose(d, offs, atol=2e-3)  # icosphere facets sit slightly inside the sphere
    r = sparsification(verts, offs, gt)
    assert r.ause < 0.02 and r.ause_random > 0.2
    assert r.mae == pytest.approx(offs.mean(), abs=2e-3)
    with pytest.raises(InputError, match="sdf_variance"):
        sparsification(verts, offs[:10], gt)


def test_write_report(tmp_path):
    import open3d as o3d

    a, b = sphere(0.5, 3), sphere(0.505, 3)
    m = evaluate_surfaces(a, b, threshold=0.01, n_points=5000, extra_thresholds=[0.005])
    rng = np.random.default_rng(0)
    sp = sparsification_curves(rng.random(100), rng.random(100))
    w = write_report(m, tmp_path / "eval", sparsification=sp)
    doc = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert doc["geometry"]["f1"] == pytest.approx(m.f1)
    assert [x["threshold"] for x in doc["geometry"]["at"]] == [0.005, 0.01]
    assert len(doc["geometry"]["curves"]["f1"]) == 100
    assert doc["sparsification"]["ause"] == pytest.approx(sp.ause)
    for k in ("prf", "sparsification"):
        assert w[k].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    pc = o3d.io.read_point_cloud(str(w["precision_ply"]))
    assert len(pc.points) == m.n_pred and pc.has_colors()
    assert not list((tmp_path / "eval").glob(".*tmp*"))  # atomic writes leave no temp files
