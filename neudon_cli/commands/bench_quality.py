"""`neudon bench quality`: ablation ladder + seed baselines + N_mc sweep on the built-in scenes, one table."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import List, Optional

import typer

from neudon_cli.helptext import ProfileName

from neudon_core.bench.quality import DEFAULT_PRESETS
from neudon_core.progress import console, results


def _csv(s: str) -> tuple[str, ...]:
    return tuple(p.strip() for p in s.split(",") if p.strip())


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("quality", help="Ablation ladder and seed baselines on the built-in object and room scenes "
                                   "(Acc, Comp, Chamfer, P, R, F1, AUSE) plus the N_mc sweep; resumable, ~hours on 2 cores.")
    def bench_quality_cmd(
        out: Path = typer.Option(Path("bench-quality"), "-o", "--output", "--out", help="working folder (scenes, runs, cached results)"),
        scenes: str = typer.Option("object,room,icl", "--scenes", help="object, room (built-in), icl (icl_livingroom1 from --data)"),
        seeds: int = typer.Option(1, "--seeds", help="training seeds of baseline, neudonatello and manhattan (mean and spread)"),
        realism: str = typer.Option("realistic", "--realism", help="built-in scenes: realistic (noise, exposure, "
                                    "white balance, highlights) | clean"),
        data: Path = typer.Option(Path("../shared/data"), "--data", help="folder holding icl_livingroom1/"),
        presets: str = typer.Option(",".join(DEFAULT_PRESETS), "--presets"),
        nmc: str = typer.Option("3,5,10,20", "--nmc", help="N_mc values swept on neudonatello ('' for none)"),
        iters: Optional[int] = typer.Option(None, "--iters", help="iterations per entry [default: the profile's]"),
        profile: ProfileName = typer.Option("cpu", "--profile"),
        res: int = typer.Option(512, "--res", help="mesh cells per axis"),
        views: Optional[int] = typer.Option(None, "--views", show_default="the scene's own"),
        size: Optional[int] = typer.Option(None, "--size", show_default="the scene's own"),
        seed: int = typer.Option(0, "--seed"),
        device: Optional[str] = typer.Option(None, "--device", show_default='auto'),
        set_: List[str] = typer.Option([], "--set", show_default='none', help="config override for every entry (key=value)"),
        markdown: Optional[Path] = typer.Option(None, "--markdown", show_default='none', help="also write the tables into this markdown file "
                                                "(section replaced in place, e.g. examples/benchmarks.md)"),
        cached: bool = typer.Option(False, "--cached", help="run nothing: tables from the entries already finished in "
                                    "OUT/results (the others listed as not run)"),
    ) -> None:
        from neudon_core.bench.quality import MD_SECTION, QualityBenchConfig, markdown_section, rich_tables, run_quality_bench
        from neudon_core.errors import ConfigError
        from neudon_core.report.markdown import replace_section

        try:
            nmc_t = tuple(int(v) for v in _csv(nmc))
        except ValueError:
            raise ConfigError(f"--nmc: expected comma-separated integers, got {nmc!r}") from None
        cfg = QualityBenchConfig(scenes=_csv(scenes), presets=_csv(presets), nmc=nmc_t, iters=iters, profile=profile,
                                 res=res, views=views, size=size, seed=seed, seeds=seeds, realism=realism, data=data,
                                 out=out, device=device, overrides=list(set_),
                                 cached_only=cached)
        command = "neudon " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        report = run_quality_bench(cfg, command=command)
        for t in rich_tables(report):
            results.print(t)
        for c in report["comparison"]:
            f = c["f1@0.01"]
            if f["delta"] is not None:
                verdict = "beats" if f["delta"] > 0 else "does not beat"
                console.print(f"{c['scene']}: neudonatello {verdict} baseline (F1@0.01 {f['baseline']:.3f} -> "
                              f"{f['neudonatello']:.3f}, means over {c['seeds']['baseline']} / {c['seeds']['neudonatello']} seeds)")
        console.print(f"wrote {out / 'quality.json'}")
        if markdown is not None:
            replace_section(markdown, MD_SECTION, markdown_section(report), title="neudon benchmarks")
            console.print(f"updated {markdown}")
