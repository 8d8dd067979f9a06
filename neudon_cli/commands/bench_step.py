"""`neudon bench step`: s/iter and peak memory, baseline vs neudonatello, both profiles, one run."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from neudon_core.progress import console, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("step", help="Seconds per training iteration and peak memory per preset and profile.")
    def bench_step_cmd(
        scene: Optional[Path] = typer.Option(None, "--scene", show_default="a small built-in object", help="scene folder"),
        presets: str = typer.Option("baseline,neudonatello", "--presets"),
        profiles: str = typer.Option("cpu,paper", "--profiles"),
        steps: int = typer.Option(10, "--steps", help="timed steps per stage (after 2 warm-up steps)"),
        set_: List[str] = typer.Option([], "--set", show_default='none', help="config override for every row, e.g. train.rays=256"),
        device: Optional[str] = typer.Option(None, "--device", show_default='auto'),
        json_out: Path = typer.Option(Path("bench-step.json"), "-o", "--output", "--json", help="where the JSON result goes"),
        workdir: Path = typer.Option(Path("runs/bench"), "--workdir", help="folder for the built-in scene"),
    ) -> None:
        from neudon_core.atomic import write_json
        from neudon_core.bench.step import bench_step
        from neudon_core.method.config import resolve_config

        pre = [p.strip() for p in presets.split(",") if p.strip()]
        pro = [p.strip() for p in profiles.split(",") if p.strip()]
        for p in pro:
            for q in pre:
                resolve_config(q, p, None, list(set_))  # bad names fail here, before any work
        res = bench_step(None if scene is None else str(scene), pre, pro, steps, list(set_), device, workdir)
        t = Table(title="neudon bench step")
        for c in ("profile", "preset", "device", "rays", "s/it stage 1", "s/it stage 2", "s/it (run mean)", "peak MiB"):
            t.add_column(c, justify="right" if c not in ("profile", "preset", "device") else "left")
        for r in res["rows"]:
            t.add_row(r["profile"], r["preset"], r["device"], str(r["rays"]), f"{r['s_it_stage1']:.3f}",
                      f"{r['s_it_stage2']:.3f}", f"{r['s_it']:.3f}", f"{r['peak_mem_mb']:.0f}")
        results.print(t)
        for k, v in res["ratios"].items():
            console.print(f"overhead {k}: [bold]{v:.2f}x[/] (paper: 0.14 / 0.11 = 1.27x)")
        write_json(json_out, res)
        console.print(f"wrote {json_out}")
