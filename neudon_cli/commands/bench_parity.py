"""`neudon bench parity`: does a device (CUDA, or the torch path on a CPU) compute what the CPU kernels do?"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from neudon_core.progress import console, make_progress, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("parity", help="One training step per stage, a held-out render and a mesh on --device against the "
                                  "CPU reference, from the same weights and the same random draws: the relative "
                                  "difference of every loss term and gradient group. Exits 1 when one is over its "
                                  "tolerance.")
    def bench_parity_cmd(
        scene: Optional[Path] = typer.Option(None, "--scene", show_default="a small built-in object", help="scene folder"),
        presets: str = typer.Option("baseline,neudonatello", "--presets"),
        profiles: str = typer.Option("cpu", "--profiles", help="cpu, paper or both (the paper profile is slow on a CPU)"),
        device: Optional[str] = typer.Option(None, "--device", show_default="cuda if present, else the CPU's torch path"),
        warm: int = typer.Option(20, "--warm", help="reference steps before the compared ones"),
        mesh_res: int = typer.Option(128, "--mesh-res", help="marching-cubes cells per axis of the compared meshes"),
        set_: List[str] = typer.Option([], "--set", show_default="none", help="config override, e.g. train.rays=256"),
        json_out: Path = typer.Option(Path("bench-parity.json"), "-o", "--output", "--json", help="where the JSON result goes"),
        workdir: Path = typer.Option(Path("runs/bench"), "--workdir", help="folder for the built-in scene"),
    ) -> None:
        from neudon_core.atomic import write_json
        from neudon_core.bench.parity import check_parity, result_dict
        from neudon_core.bench.step import builtin_scene
        from neudon_core.device import pick_device
        from neudon_core.errors import InputError
        from neudon_core.method.config import resolve_config
        from neudon_core.method.stages import switch_step

        pre = [p.strip() for p in presets.split(",") if p.strip()]
        pro = [p.strip() for p in profiles.split(",") if p.strip()]
        if warm < 0 or mesh_res < 8:
            raise InputError(f"--warm must be >= 0 and --mesh-res >= 8, got {warm} and {mesh_res}")
        cfgs = {(p, q): resolve_config(q, p, None, list(set_)) for p in pro for q in pre}  # bad names fail here
        dev = pick_device(device)
        scene_dir = str(scene) if scene is not None else builtin_scene(workdir)
        total = sum(warm + 4 for _ in cfgs)
        out = []
        with make_progress(transient=True) as bar:
            task = bar.add_task("parity", total=total, status="")
            for (p, q), cfg in cfgs.items():
                bar.update(task, status=f"{p} / {q}")
                if switch_step(cfg) <= warm:
                    console.print(f"[yellow]note[/]: {p}/{q} switches to stage 2 at step {switch_step(cfg)}, before "
                                  f"--warm {warm}; stage 1 is not compared")
                out.append(check_parity(scene_dir, q, p, dev, list(set_), warm=warm, mesh_res=mesh_res,
                                        progress=lambda: bar.advance(task)))
        for r in out:
            t = Table(title=f"{r.profile} / {r.preset}: {r.target} against {r.reference}")
            for c in ("check", "difference", "tolerance", "", "values"):
                t.add_column(c, justify="right" if c in ("difference", "tolerance") else "left")
            for c in r.checks:
                t.add_row(c.what, f"{c.value:.3g}", f"{c.limit:.3g}", "ok" if c.ok else "[red]over[/]", c.note)
            results.print(t)
        res = result_dict(out)
        res["scene"] = scene_dir
        write_json(json_out, res)
        console.print(f"wrote {json_out}")
        bad = sum(not c.ok for r in out for c in r.checks)
        if bad:
            console.print(f"[red]parity failed[/]: {bad} check(s) over tolerance on {out[0].target}")
            raise typer.Exit(1)
        console.print(f"parity: every check within tolerance on {out[0].target}")
