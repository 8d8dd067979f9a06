"""`neudon bench uncertainty RUN`: does the learned uncertainty rank the error and find textureless parts?"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from neudon_core.progress import console, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("uncertainty", help="Uncertainty diagnostics of a meshed run: Spearman of the variance with the "
                                       "geometric error and the colour residual, variance / scale / w by part, the "
                                       "share of samples below the scale bound per stage, and error | variance | "
                                       "scale pictures of held-out views.")
    def bench_uncertainty_cmd(
        run: Path = typer.Argument(..., help="a run folder with mesh.ply (neudon fit + neudon mesh)"),
        views: int = typer.Option(2, "--views", help="held-out views to render"),
        width: int = typer.Option(160, "--width", help="render width of each view"),
        out: Optional[Path] = typer.Option(None, "-o", "--output", "--out", help="where uncertainty.json and the PNGs go "
                                           "[default: RUN/uncertainty]"),
    ) -> None:
        from neudon_core.bench.uncertainty import UncertaintyBenchConfig, rich_tables, run_uncertainty_bench

        with console.status("uncertainty diagnostics (mesh error, held-out renders)"):
            report = run_uncertainty_bench(UncertaintyBenchConfig(run=run, views=views, width=width, out=out))
        for t in rich_tables(report):
            results.print(t)
        console.print(f"wrote {Path(report['out']) / 'uncertainty.json'} and {len(report['views'])} picture(s)")
