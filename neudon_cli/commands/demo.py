"""`neudon demo`: synthetic scene -> fit -> mesh -> eval -> DIR/report (report.md, PNGs, metrics.json)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from neudon_cli.helptext import ProfileName
from rich.table import Table

from neudon_cli.helptext import preset_help, preset_metavar
from neudon_core.progress import results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("demo", help="Run the whole pipeline on the built-in synthetic scene and write DIR/report/report.md.")
    def demo_cmd(
        output: Path = typer.Option(Path("demo-out"), "-o", "--output", help="output folder (scene/, run/, report/)"),
        iters: Optional[int] = typer.Option(None, "--iters", help="training iterations [default: the profile's]"),
        profile: Optional[ProfileName] = typer.Option(None, "--profile",
                                              help="[default: cpu, on a GPU too: the paper profile's 300k "
                                                   "iterations take hours even there]"),
        preset: str = typer.Option("neudonatello", "--preset", metavar=preset_metavar(), help=preset_help()),
        res: int = typer.Option(512, "--res", help="mesh cells per axis over [-1, 1]^3"),
        views: Optional[int] = typer.Option(None, "--views", help="synthetic views (every 8th is held out) [default: 64]"),
        size: Optional[int] = typer.Option(None, "--size", help="image side in pixels [default: 160]"),
        kind: str = typer.Option("object", "--scene", help="built-in scene: object | room"),
        seed: int = typer.Option(0, "--seed", help="camera layout seed"),
        no_masks: bool = typer.Option(False, "--no-masks", help="the object without masks (as most real captures come)"),
        device: str = typer.Option("auto", "--device", help="auto, cpu or cuda"),
        force: bool = typer.Option(False, "--force", help="overwrite an earlier demo in DIR"),
        overrides: Optional[List[str]] = typer.Option(None, "--set", show_default='none', help="trainer config key=value (repeatable)"),
    ) -> None:
        from neudon_core.demo import DemoConfig, run_demo

        dc = DemoConfig(out=output, kind=kind, preset=preset, profile=profile, iters=iters, res=res, views=views, size=size,
                        seed=seed, masks=not no_masks, device=None if device == "auto" else device, force=force, overrides=list(overrides or []))
        r = run_demo(dc)
        m = r.metrics
        t = Table(title=f"neudon demo -> {r.report_dir / 'report.md'}")
        t.add_column("metric")
        t.add_column("value", justify="right")
        for k, label, d in (("accuracy", "Accuracy", 5), ("completeness", "Completeness", 5), ("chamfer", "Chamfer", 5)):
            t.add_row(label, _f(m.get(k), d))
        for th in ("0.005", "0.01"):
            t.add_row(f"P / R @ {th}", f"{_f(m.get(f'precision@{th}'))} / {_f(m.get(f'recall@{th}'))}")
            t.add_row(f"[bold]F1 @ {th}[/]", f"[bold]{_f(m.get(f'f1@{th}'))}[/]")
        t.add_row("AUSE", _f(m.get("ause")))
        t.add_row("PSNR (held-out)", _f(m.get("psnr"), 2))
        t.add_row("wall time", " / ".join(f"{k} {v:.0f}s" for k, v in r.timings.items()))
        results.print(t)


def _f(v, d: int = 4) -> str:
    from neudon_core.report.markdown import fmt

    return fmt(v, d)
