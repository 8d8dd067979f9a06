"""The one hash-grid config: the run config's `grid` section, and what every grid (geometry, proposals,
background, the uncertainty network's frozen copy) is built from. Torch-free, so configs load without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from neudon_core.errors import ConfigError

IMPLS = ("fast", "reference")


@dataclass
class HashGridConfig:
    """Hash-grid hyper-parameters; level resolutions grow geometrically from `base_res` to `finest_res`."""

    n_levels: int = 16
    n_features: int = 8
    log2_table: int = 19
    base_res: int = 32
    finest_res: int = 2048
    init_scale: float = 1e-4  # table init U(-init_scale, init_scale)
    impl: str = "fast"  # "fast" (sparse table gradient + lazy AdamW rows) or "reference" (dense, for tests)
    bound: float = 1.0  # the grid covers [-bound, bound]^3; inputs outside are clamped (zero gradient there)

    @classmethod
    def paper(cls) -> "HashGridConfig":
        """METHOD.md: 16 levels, base 2^5, finest 2^11, 8 features, 2^19 rows per level."""
        return cls()

    @classmethod
    def proposal(cls, finest: int) -> "HashGridConfig":
        """Proposal density fields (METHOD.md): 5 levels up to `finest` (64, 256), 2^17 rows, 2 features."""
        return cls(n_levels=5, n_features=2, log2_table=17, base_res=16, finest_res=finest)

    def like(self, **changes) -> "HashGridConfig":
        return replace(self, **changes)

    def growth(self) -> float:
        if self.n_levels == 1:
            return 1.0
        return math.exp((math.log(self.finest_res) - math.log(self.base_res)) / (self.n_levels - 1))

    def resolutions(self) -> list[int]:
        """Cells per axis of each level (floor of base * growth^l; the last one is `finest_res`)."""
        b = self.growth()
        return [int(math.floor(self.base_res * b**lvl + 1e-6)) for lvl in range(self.n_levels)]

    def validate(self) -> None:
        if self.n_levels < 1 or self.n_features < 1:
            raise ConfigError(f"hash grid: n_levels and n_features must be >= 1 (got {self.n_levels}, {self.n_features})")
        if not 1 <= self.log2_table <= 30:
            raise ConfigError(f"hash grid: log2_table must be in [1, 30] (got {self.log2_table})")
        if self.base_res < 1 or self.finest_res < self.base_res:
            raise ConfigError(f"hash grid: need 1 <= base_res <= finest_res (got {self.base_res}, {self.finest_res})")
        if self.bound <= 0:
            raise ConfigError(f"hash grid: bound must be > 0 (got {self.bound})")
