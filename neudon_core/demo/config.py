"""Settings of `neudon demo`: one dataclass, defaults chosen to meet the demo's acceptance on 2 CPU cores."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError
from ..pipeline import THRESHOLDS  # noqa: F401  (normalised units; re-exported for the demo report)

MARKER = "demo.json"  # written first into DIR: lets --force tell a demo folder from anything else


@dataclass
class DemoConfig:
    out: Path = Path("demo-out")
    kind: str = "object"  # built-in synthetic scene
    preset: str = "neudonatello"
    profile: str | None = None  # None: cpu, on a GPU too: a smoke test of minutes, not the paper's 300k iterations
    iters: int | None = None  # None: the profile's own default
    res: int = 512  # mesh cells per axis over [-1, 1]^3: voxel 0.0039, below the 0.005 threshold
    views: int | None = None  # None: the synthetic scene's default
    size: int | None = None  # image side in pixels; None: the scene's default
    seed: int = 0
    masks: bool = True  # False: the object without masks, as most phone / SfM captures come
    device: str | None = None
    force: bool = False
    overrides: list[str] = field(default_factory=list)  # `--set key=value` for the trainer config
    snapshot_size: int = 512
    progress: bool = True

    def validate(self) -> None:
        if self.res < 16:
            raise ConfigError(f"--res must be at least 16, got {self.res}")
        if self.iters is not None and self.iters < 1:
            raise ConfigError(f"--iters must be positive, got {self.iters}")
        if self.views is not None and self.views < 3:
            raise ConfigError(f"--views must be at least 3 (some views are held out), got {self.views}")
        if self.size is not None and self.size < 16:
            raise ConfigError(f"--size must be at least 16 pixels, got {self.size}")
        if self.snapshot_size < 64:
            raise ConfigError(f"snapshot size must be at least 64 pixels, got {self.snapshot_size}")
