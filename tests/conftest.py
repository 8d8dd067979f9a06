"""Fixtures shared by the tests; plain helpers live in helpers.py."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_scene(tmp_path_factory) -> Path:
    """A 6-view 24 px synthetic object (2 held out), made once per test session."""
    from neudon_core.synthetic.scenes import generate_scene

    out = tmp_path_factory.mktemp("tiny") / "scene"
    generate_scene(out, kind="object", n_views=6, width=24, height=24, spp=1, mesh_resolution=48, progress=False,
                   test_every=3)
    return out


@pytest.fixture(scope="session")
def room48_dir(tmp_path_factory) -> Path:
    """The built-in room, 48 views at 192x144 (its lines and box tests), made once per test session."""
    from neudon_core.synthetic.scenes import generate_scene

    out = tmp_path_factory.mktemp("room48") / "s"
    generate_scene(out, "room", n_views=48, width=192, height=144, spp=1, progress=False)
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
