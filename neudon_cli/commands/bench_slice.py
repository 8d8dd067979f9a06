"""`neudon bench slice RUN`: a picture of the trained SDF on a plane, beside the ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

import typer

from neudon_core.progress import console


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("slice", help="The trained SDF on an axis-aligned plane of the normalised region (PNG): its zero "
                                 "level, the ground truth near the plane and the cameras; shows where a wall bulges "
                                 "or a floor never closes.")
    def bench_slice_cmd(
        run: Path = typer.Argument(..., help="a run folder (neudon fit)"),
        axis: Literal["x", "y", "z"] = typer.Option("z", "--axis"),
        at: float = typer.Option(0.0, "--at", help="plane position in normalised units, in [-1, 1]"),
        res: int = typer.Option(384, "--res", help="samples per side"),
        clip: float = typer.Option(0.1, "--clip", help="colour range of the SDF, +- this"),
        out: Optional[Path] = typer.Option(None, "-o", "--output", help="PNG [default: RUN/slice_<axis><at>.png]"),
    ) -> None:
        from neudon_core.errors import ConfigError
        from neudon_core.report.sdf_slice import save_sdf_slice
        from neudon_core.checkpoint import load_surface_field

        if not -1.0 <= at <= 1.0 or res < 16 or clip <= 0:
            raise ConfigError("--at must be in [-1, 1], --res at least 16 and --clip positive")
        surface, scene = load_surface_field(run)
        path = out or Path(run) / f"slice_{axis}{at:+.2f}.png"
        save_sdf_slice(surface, scene, path, axis, at, res, clip)
        console.print(f"wrote {path}")
