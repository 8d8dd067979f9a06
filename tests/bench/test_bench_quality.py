"""`neudon bench quality` at a tiny setting: one real entry, its cache, and tables rebuilt from the cache."""

from __future__ import annotations

import math

import pytest

from neudon_core.bench.quality import QualityBenchConfig, markdown_section, run_quality_bench

TINY = ["train.rays=64", "proposal.samples=16,8", "proposal.n_final=8", "grid.n_levels=4", "grid.log2_table=12",
        "model.geo_hidden=16", "model.z_dim=16", "model.unc_hidden=16", "model.color_hidden=16",
        "train.preview_every=0", "train.eval_views=1", "train.ckpt_every=20", "train.chunk=512"]


@pytest.mark.e2e
def test_tiny_bench_runs_caches_and_rebuilds(tmp_path, capsys):
    base = dict(scenes=("room",), nmc=(), iters=20, res=32, views=8, size=32, out=tmp_path / "bq", overrides=TINY)
    r1 = run_quality_bench(QualityBenchConfig(presets=("baseline",), **base))
    (e,) = r1["entries"]
    assert not e["cached"] and e["key"] == "room-baseline"
    assert all(math.isfinite(e["metrics"][k]) for k in ("chamfer", "f1@0.01", "psnr"))
    # the same settings come from the cache; `--cached` runs nothing and lists what is missing
    r2 = run_quality_bench(QualityBenchConfig(presets=("baseline", "neudonatello"), cached_only=True, **base))
    got = {x["key"]: x for x in r2["entries"]}
    assert got["room-baseline"]["cached"] and got["room-baseline"]["metrics"] == e["metrics"]
    assert got["room-neudonatello"].get("missing")
    md = markdown_section(r2)
    assert "not run" in md and "rebuilt from the finished entries" in md
    # other settings do not reuse the cached entry
    r3 = run_quality_bench(QualityBenchConfig(presets=("baseline",), cached_only=True, **{**base, "res": 48}))
    assert r3["entries"][0].get("missing")
    # a finished fit whose evaluation never reached the cache (a crash, Ctrl-C) is reused, not refitted: its
    # config.json holds the config as resolved for the scene (background, appearance, capacity), the entry's not
    (tmp_path / "bq" / "results" / "room-baseline.json").unlink()
    capsys.readouterr()
    r_again = run_quality_bench(QualityBenchConfig(presets=("baseline",), **base))
    assert r_again["entries"][0]["fit"].get("reused") and "a run of other settings" not in capsys.readouterr().err
    # a run folder of other training settings is replaced, and the bench says so
    r4 = run_quality_bench(QualityBenchConfig(presets=("baseline",), **{**base, "iters": 10}))
    assert not r4["entries"][0]["cached"] and r4["entries"][0]["fit"]["step"] == 10
    assert "a run of other settings" in capsys.readouterr().err  # the console writes to stderr


def test_seeds_repeat_baseline_and_neudonatello_and_report_mean_and_spread(tmp_path):
    from neudon_core.bench.quality import entry_config, ladder_comparison, plan, seed_rows

    cfg = QualityBenchConfig(scenes=("room",), presets=("baseline", "neudonatello", "n"), nmc=(), seeds=3,
                             out=tmp_path)
    keys = {e.key: e for e in plan(cfg)}
    assert {"room-baseline-seed1", "room-baseline-seed2", "room-neudonatello-seed2"} <= set(keys)
    assert not any(k.startswith("room-n-seed") for k in keys)  # other rungs: one seed
    assert entry_config(cfg, keys["room-baseline-seed2"]).train.seed == 2
    assert entry_config(cfg, keys["room-baseline"]).train.seed == 0
    res = [{"scene": "room", "preset": p, "group": g, "metrics": {"f1@0.01": f, "f1@0.005": f, "chamfer": 0.1}}
           for p, g, f in (("baseline", "ladder", 0.30), ("baseline", "seed", 0.32), ("neudonatello", "ladder", 0.34),
                           ("neudonatello", "seed", 0.36))]
    (c,) = ladder_comparison(res)
    assert c["f1@0.01"]["delta"] == pytest.approx(0.04) and c["seeds"] == {"baseline": 2, "neudonatello": 2}
    assert c["f1@0.01"]["baseline_std"] == pytest.approx(0.01414, rel=1e-3)
    heads, rows = seed_rows({"entries": res})
    assert rows[0][:3] == ["room", "baseline", "2"] and "±" in rows[0][3]


def test_bad_seeds_and_realism_are_refused(tmp_path):
    from neudon_core.errors import ConfigError

    with pytest.raises(ConfigError, match="--seeds"):
        QualityBenchConfig(seeds=0, out=tmp_path).validate()
    with pytest.raises(ConfigError, match="--realism"):
        QualityBenchConfig(realism="grainy", out=tmp_path).validate()


def test_a_preset_with_the_same_config_reuses_the_finished_fit(tmp_path):
    import json

    from neudon_core.bench.quality import _signature, cached_entry, entry_config, plan, table_rows

    cfg = QualityBenchConfig(scenes=("room",), presets=("na", "position", "n"), nmc=(), out=tmp_path)
    keys = {e.key: e for e in plan(cfg)}
    assert cached_entry(cfg, keys["room-position"]) is None  # nothing finished yet
    na = keys["room-na"]
    (tmp_path / "results").mkdir()
    doc = {"key": na.key, "scene": "room", "preset": "na", "group": na.group, "metrics": {"f1@0.01": 0.3},
           "signature": _signature(cfg, entry_config(cfg, na))}
    (tmp_path / "results" / "room-na.json").write_text(json.dumps(doc))
    got = cached_entry(cfg, keys["room-position"])
    assert got is not None and got["same_as"] == "room-na" and got["preset"] == "position"
    assert got["metrics"] == doc["metrics"]
    assert cached_entry(cfg, keys["room-n"]) is None  # another config: not reused
    _, rows, _, _ = table_rows({"entries": [got], "settings": {"nmc": []}})
    assert rows[0][1] == "position (= na: the same config)"
