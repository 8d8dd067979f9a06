"""`neudon demo` end to end at a tiny setting: every report file is written and holds finite metrics."""

from __future__ import annotations

import json
import math

import pytest

from neudon_core.demo import DemoConfig, run_demo
from neudon_core.errors import InputError

TINY = ["train.rays=128", "proposal.samples=16,8", "proposal.n_final=16", "grid.n_levels=4", "grid.log2_table=12",
        "model.geo_hidden=32", "model.z_dim=32", "model.unc_hidden=32", "model.color_hidden=32",
        "train.preview_every=0", "train.eval_views=1", "train.ckpt_every=50"]


@pytest.mark.e2e
def test_tiny_demo_writes_the_report(tmp_path):
    out = tmp_path / "demo"
    dc = DemoConfig(out=out, profile="cpu", iters=60, res=64, views=9, size=48, overrides=TINY, snapshot_size=96,
                    progress=False)
    r = run_demo(dc)
    rep = out / "report"
    for name in ("mesh.ply", "metrics.json", "report.md", "error_view0.png", "error_view1.png",
                 "view_rgb.png", "view_depth.png", "view_normal.png", "view_uncertainty.png"):
        assert (rep / name).is_file() and (rep / name).stat().st_size > 0, name
    doc = json.loads((rep / "metrics.json").read_text())
    m = doc["metrics"]
    for k in ("accuracy", "completeness", "chamfer", "f1@0.005", "f1@0.01", "ause", "psnr"):
        assert isinstance(m[k], (int, float)) and math.isfinite(m[k]), k
    assert 0.0 <= m["f1@0.01"] <= 1.0 and m["chamfer"] > 0
    assert r.metrics["chamfer"] == pytest.approx(m["chamfer"])
    assert "F1" in (rep / "report.md").read_text()
    # running again into the same folder is refused without --force (nothing is overwritten)
    with pytest.raises(InputError, match="not empty"):
        run_demo(DemoConfig(out=out, profile="cpu", iters=60, res=64, views=9, size=48, overrides=TINY, progress=False))


def test_the_demo_takes_the_cpu_profile_on_a_gpu_too(tmp_path, monkeypatch):
    """A smoke test of minutes: the paper profile's 300k iterations would take hours on a GPU."""
    import torch

    import neudon_core.train as train_mod
    from neudon_core.demo import pipeline

    class Stop(Exception):
        pass

    seen = []
    real = train_mod.resolve_config
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(train_mod, "resolve_config", lambda *a, **k: seen.append(real(*a, **k)) or seen[-1])
    monkeypatch.setattr(pipeline, "prepare_out_dir", lambda *a: (_ for _ in ()).throw(Stop()))
    for profile, want in ((None, "cpu"), ("paper", "paper")):
        with pytest.raises(Stop):
            run_demo(DemoConfig(out=tmp_path / "d", profile=profile, progress=False))
        assert seen[-1].profile == want
