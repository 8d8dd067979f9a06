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
