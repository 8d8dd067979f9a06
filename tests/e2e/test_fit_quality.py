"""Issue 5's quality bar on the built-in synthetic object, cpu profile (slow: ~12 minutes on 2 cores).

Run with `python3 -m pytest -q -m slow tests/e2e/test_fit_quality.py`.
"""

from __future__ import annotations

import time

import pytest

from neudon_core.evaluate.sdf_on_gt import sdf_on_gt
from neudon_core.synthetic.scenes import generate_scene
from neudon_core.train import fit, resolve_config


@pytest.mark.slow
def test_cpu_profile_fits_the_synthetic_object(tmp_path):
    t0 = time.perf_counter()
    scene = tmp_path / "scene"
    generate_scene(scene, "object", progress=False)
    cfg = resolve_config("neudonatello", "cpu")
    r = fit(scene, tmp_path / "run", cfg, device="cpu", show_progress=False)
    q = sdf_on_gt(tmp_path / "run", n_points=10_000, seed=0, device="cpu")
    wall = time.perf_counter() - t0
    print(f"\nfit quality: {r.step} its, {r.s_per_it:.3f} s/it, wall {wall:.0f} s, held-out PSNR {r.psnr_test:.2f} dB, "
          f"mean |SDF| on GT {q.mean_abs:.5f} = {q.mean_abs_pct_radius:.3f}% of radius {q.bounding_radius:.3f}")
    assert r.status == "done"
    assert q.mean_abs_pct_radius < 0.5
    assert r.psnr_test is not None and r.psnr_test >= 30.0


@pytest.mark.slow
def test_cpu_profile_fits_the_unmasked_object(tmp_path):
    """Issue 15, acceptance 1: the demo object without masks, the default fit (no --set): >= 28 dB held out,
    F1@0.01 >= 0.95. Its 15 minutes on 2 cores are a benchmark's target, not an assert here (machines differ
    up to 1.5x from run to run): `neudon bench real --captures demo_nomask` times the same fit against it."""
    from neudon_core.pipeline import fit_mesh_eval

    t0 = time.perf_counter()
    scene = tmp_path / "scene"
    generate_scene(scene, "object", progress=False, masks=False)
    cfg = resolve_config("neudonatello", "cpu")
    e = fit_mesh_eval(scene, tmp_path / "run", cfg, res=512, device="cpu", progress=False)
    wall = time.perf_counter() - t0
    print(f"\nunmasked object: {e.fit['step']} its, {e.fit['s_per_it']:.3f} s/it, wall {wall:.0f} s, held-out PSNR "
          f"{e.metrics['psnr']:.2f} dB, F1@0.01 {e.metrics['f1@0.01']:.3f}, Chamfer {e.metrics['chamfer']:.4f}")
    assert e.metrics["psnr"] >= 28.0
    assert e.metrics["f1@0.01"] >= 0.95
