"""One factory for every hash grid the fields use: the shared encoding when present, else the stand-in."""

from __future__ import annotations

from torch import nn

from .grid_standin import GridSpec, StandInHashGrid


def make_grid(spec: GridSpec, impl: str = "auto") -> nn.Module:
    """`impl`: "auto" (encoding.HashGrid if importable), "standin", or an encoding impl name."""
    if impl != "standin":
        try:
            from .encoding import HashGrid, HashGridConfig  # type: ignore[attr-defined]
        except Exception:
            if impl not in ("auto",):
                raise
        else:
            cfg = HashGridConfig(n_levels=spec.n_levels, n_features=spec.n_features, log2_table=spec.log2_table,
                                 base_res=spec.base_res, finest_res=spec.finest_res, bound=spec.bound,
                                 init_scale=spec.init_scale)
            return HashGrid(cfg, impl="fast" if impl == "auto" else impl)
    return StandInHashGrid(spec)
