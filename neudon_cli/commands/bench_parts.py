"""`neudon bench parts RUN`: the error of a run's mesh by part of a built-in scene, seen from its cameras."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from neudon_core.progress import console, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("parts", help="Where a run's mesh is wrong: per part of a built-in synthetic scene (share of the "
                                 "GT within the threshold, median signed offset along the GT normal) and the "
                                 "error-coloured mesh seen from the scene's cameras (inside a room).")
    def bench_parts_cmd(
        run: Path = typer.Argument(..., help="a run folder (neudon fit, then neudon mesh)"),
        mesh: Optional[Path] = typer.Option(None, "--mesh", show_default="RUN/mesh.ply", help="the mesh to measure"),
        threshold: float = typer.Option(0.01, "--threshold", help="distance threshold, normalised units"),
        views: int = typer.Option(3, "--views", help="scene cameras to look from"),
        out: Optional[Path] = typer.Option(None, "-o", "--output", show_default="RUN/parts", help="output folder"),
    ) -> None:
        from neudon_core.bench.parts import PartsConfig, run_parts
        from neudon_core.errors import ConfigError

        if threshold <= 0 or views < 1:
            raise ConfigError("--threshold must be positive and --views at least 1")
        rep = run_parts(PartsConfig(run=str(run), mesh=None if mesh is None else str(mesh), threshold=threshold,
                                    views=views, out=None if out is None else str(out)))
        t = Table(title=f"{run}: GT points by part (threshold {threshold:g}, normalised)")
        for c in ("part", "share of GT", f"within {threshold:g}", f"within {2 * threshold:g}", "median |d|",
                  "median signed d"):
            t.add_column(c, justify="left" if c == "part" else "right")
        for r in rep["parts"]:
            t.add_row(r["part"], f"{r['share']:.1%}", f"{r['within']:.3f}", f"{r['within_2t']:.3f}",
                      f"{r['median_abs']:.4f}", f"{r['median_signed']:+.4f}")
        results.print(t)
        console.print(f"{rep['sign']}; picture: {rep['picture']}", highlight=False)
