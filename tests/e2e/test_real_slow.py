"""Issue 15's real captures through prepare -> fit -> mesh at the default cpu-profile fit (slow: 15-25 minutes
each on 2 cores; `python3 -m pytest -q -m slow tests/e2e/test_real_slow.py`). Each entry is `neudon bench real`'s
own code; the thresholds are the issue's acceptance points."""

from __future__ import annotations

import pytest

from helpers import shared_data

# capture -> (least held-out PSNR, in the masks where it has them; least largest-component share of faces)
BARS = {"dtu_scan24": (26.0, 0.95), "fox": (24.0, 0.90), "figurine": (24.0, 0.90), "lego": (24.0, 0.0),
        "lego_nomask": (24.0, 0.0)}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BARS))
def test_real_capture_reconstructs(name, tmp_path):
    from neudon_core.bench.real import RealBenchConfig, capture, run_entry

    data = shared_data()
    c = capture(name)
    shared_data(c.folder)
    r = run_entry(RealBenchConfig(captures=(name,), data=data, out=tmp_path), c)
    psnr = r["psnr_mask"] if r["psnr_mask"] is not None else r["psnr"]
    least_psnr, least_component = BARS[name]
    print(f"\n{name}: held-out PSNR {r['psnr']:.2f} dB (in masks {r['psnr_mask']}), largest component "
          f"{r['largest_component']:.1%}, outside ROI {r['outside_roi']:.1%}, {r['fit_s'] / 60:.1f} min")
    assert psnr >= least_psnr
    assert r["largest_component"] >= least_component
    assert r["faces"] > 0
