"""`neudon bench encoding`: hash-grid speed and memory, sparse fast path vs dense reference, in one run."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from neudon_core.atomic import write_json
from neudon_core.bench.encoding import SIZES, EncodingBenchConfig, cases, run_bench
from neudon_core.errors import ConfigError
from neudon_core.progress import console, results, make_progress


def _ints(text: str, what: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--{what}: expected comma-separated integers, got {text!r}") from None


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("encoding", help="Time forward, backward and optimiser step of the hash grid: fast vs dense reference.")
    def _cmd(
        sizes: str = typer.Option(",".join(SIZES), help=f"Comma-separated grid sizes: {', '.join(SIZES)}."),
        points: int = typer.Option(512 * 48, help="Points per batch (ray samples); also measured at each --scales."),
        scales: str = typer.Option("1,4", help="Multiples of --points to measure."),
        repeats: int = typer.Option(5, help="Timed steps per case (median reported), after two warm-up steps."),
        device: str = typer.Option("auto", help="auto, cpu or cuda."),
        threads: int = typer.Option(0, help="Torch threads per worker (0: torch default)."),
        json_out: Path = typer.Option(Path("bench-encoding.json"), "-o", "--output", "--json", help="Where to write the JSON results."),
    ) -> None:
        cfg = EncodingBenchConfig(
            sizes=tuple(s.strip() for s in sizes.split(",") if s.strip()),
            points=points,
            scales=_ints(scales, "scales"),
            repeats=repeats,
            device=device,
            threads=threads,
        )
        cfg.validate()
        with make_progress() as progress:
            task = progress.add_task("bench encoding", total=len(cases(cfg)), status="")

            def on_case(r) -> None:
                progress.update(task, advance=1, status=f"{r.size} {r.points} {r.impl}: {r.total_s:.3f} s")

            result = run_bench(cfg, on_case=on_case)
        table = Table(title=f"hash grid: forward + backward + optimiser step ({result['cases'][0]['device']})")
        for col in ("size", "points", "impl", "forward s", "backward s", "step s", "total s", "peak MB", "speed-up"):
            table.add_column(col, justify="left" if col in ("size", "impl") else "right")
        ratio = {(r["size"], r["points"], "fast"): r["speedup_total"] for r in result["ratios"]}
        ratio.update({(r["size"], r["points"], "fast-torch"): r["speedup_total_fast_torch"] for r in result["ratios"]})
        ratio.update({(r["size"], r["points"], "floor"): r.get("speedup_total_floor") for r in result["ratios"]})
        for c in result["cases"]:
            x = ratio.get((c["size"], c["points"], c["impl"]))
            speed = "" if x is None else (f"max {x:.1f}x" if c["impl"] == "floor" else f"{x:.1f}x")
            table.add_row(
                c["size"], str(c["points"]), c["impl"], f"{c['forward_s']:.3f}", f"{c['backward_s']:.3f}",
                f"{c['step_s']:.3f}", f"{c['total_s']:.3f}", f"{c['peak_mb']:.0f}", speed,
            )
        results.print(table)
        if any(c["impl"] == "floor" for c in result["cases"]):
            console.print("floor: the bare memory traffic of the batch (gather, scatter, touched rows) with nothing "
                          "computed; 'max' is the most any implementation could gain over the reference here.")
        write_json(json_out, result)
        console.print(f"wrote {json_out}")
