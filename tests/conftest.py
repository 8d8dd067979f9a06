"""Shared test helpers: where the real test data lies, and a skip when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_data(*parts: str) -> Path:
    """Path into ../shared/data; skips the calling test with a clear message when it is absent."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"shared test data not found: {p}")
    return p


# a tiny but complete training config (small grid and MLPs, few rays and samples): a step takes milliseconds
TINY = ["train.rays=64", "proposal.samples=16,8", "proposal.n_final=8", "grid.n_levels=4", "grid.log2_table=12",
        "model.geo_hidden=16", "model.z_dim=16", "model.unc_hidden=16", "model.color_hidden=16",
        "train.log_every=5", "train.preview_every=0", "train.eval_views=0", "train.ckpt_every=20", "train.chunk=512"]


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Path:
    """A 6-view 24 px synthetic object (2 held out), made once per test session."""
    from neudon_core.synthetic.scenes import generate_scene

    out = tmp_path_factory.mktemp("tiny") / "scene"
    generate_scene(out, kind="object", n_views=6, width=24, height=24, spp=1, mesh_resolution=48, progress=False,
                   test_every=3)
    return out


@pytest.fixture(autouse=True)
def _few_threads(monkeypatch):
    """Keep the suite deterministic across machines."""
    import torch

    torch.manual_seed(0)
    yield


@pytest.fixture
def one_thread():
    """Two intra-op threads on a busy 2-core machine make small ops 10-50x slower (barrier waits)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
