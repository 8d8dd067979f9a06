"""One factory for every hash grid the fields use (geometry, proposals, background)."""

from __future__ import annotations

from .encoding import HashGrid, HashGridConfig


def make_grid(spec: HashGridConfig, impl: str = "auto") -> HashGrid:
    """`impl`: "fast" (sparse table gradient, for big tables), "reference" (dense gradient) or "auto" (= fast)."""
    return HashGrid(spec, impl="fast" if impl == "auto" else impl)
