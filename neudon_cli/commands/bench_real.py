"""`neudon bench real`: the real captures of the shared data through prepare -> fit -> mesh, one table."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import List, Optional

import typer

from neudon_cli.helptext import ProfileName

from neudon_core.progress import console, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("real", help="Real captures (DTU, fox, figurine, lego with and without masks, ICL living room) "
                                "through prepare -> fit -> mesh at the default fit: held-out PSNR, mesh sanity, time, "
                                "a picture each; resumable, ~15-25 min per capture on 2 cores. demo_nomask, the "
                                "built-in object without masks, is scored against its own mesh and timed against "
                                "15 minutes.")
    def bench_real_cmd(
        out: Path = typer.Option(Path("bench-real"), "-o", "--output", "--out", help="working folder (scenes, runs, cached results)"),
        data: Path = typer.Option(Path("../shared/data"), "--data", help="the shared data folder"),
        captures: str = typer.Option(",".join(_names()), "--captures", help="comma-separated capture names"),
        preset: str = typer.Option("neudonatello", "--preset"),
        profile: ProfileName = typer.Option("cpu", "--profile"),
        iters: Optional[int] = typer.Option(None, "--iters", help="iterations per capture [default: the profile's]"),
        res: int = typer.Option(384, "--res", help="mesh cells per axis"),
        set_: List[str] = typer.Option([], "--set", show_default='none', help="config override for every capture (key=value)"),
        pictures: Optional[Path] = typer.Option(None, "--pictures", show_default='none', help="also copy the pictures here (e.g. examples/real)"),
        markdown: Optional[Path] = typer.Option(None, "--markdown", show_default='none', help="write the table into this markdown file "
                                                "(section replaced in place, e.g. examples/benchmarks.md)"),
        cached: bool = typer.Option(False, "--cached", help="run nothing: the table from finished entries"),
        device: Optional[str] = typer.Option(None, "--device", show_default='auto'),
    ) -> None:
        from neudon_core.bench.real import MD_SECTION, RealBenchConfig, markdown_section, rich_table, run_real_bench

        cfg = RealBenchConfig(captures=tuple(p.strip() for p in captures.split(",") if p.strip()), data=data, out=out,
                              preset=preset, profile=profile, iters=iters, res=res, overrides=list(set_),
                              pictures=pictures, device=device, cached_only=cached)
        entries = run_real_bench(cfg)
        results.print(rich_table(entries, results))
        if markdown is not None:
            from neudon_core.report.markdown import replace_section

            cmd = "neudon " + " ".join(shlex.quote(a) for a in sys.argv[1:])
            replace_section(markdown, MD_SECTION, "## Real captures (`neudon bench real`)\n\n" + markdown_section(entries, cmd))
            console.print(f"wrote the table into {markdown}")


def _names() -> tuple[str, ...]:
    from neudon_core.bench.real import NAMES

    return NAMES
