"""`neudon mesh RUN`: narrow-band marching cubes of a trained run; `neudon bench mesh`."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from neudon_core.progress import console, results


def _summary(title: str, rows: list[tuple[str, str]]) -> Table:
    t = Table(title=title, show_header=False)
    t.add_column("", style="bold")
    t.add_column("", justify="right")
    for k, v in rows:
        t.add_row(k, v)
    return t


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("mesh", help="Extract a mesh (world frame, vertex colours, SDF variance) from a trained run.")
    def mesh_cmd(
        run: Path = typer.Argument(..., help="run folder written by `neudon fit`"),
        res: str = typer.Option("2048", "--res", metavar="INT", help="grid cells per axis over the bounds"),
        block: str = typer.Option("128", "--block", metavar="INT", help="cells per block edge (a power of two is fastest)"),
        bounds: Optional[str] = typer.Option(None, "--bounds", help="xmin,ymin,zmin,xmax,ymax,zmax in normalised units [default: -1,-1,-1,1,1,1]"),
        keep_largest: bool = typer.Option(False, "--keep-largest", help="keep only the largest connected component"),
        keep_outside: bool = typer.Option(False, "--keep-outside", help="objects: keep faces outside the unit sphere "
                                          "(never supervised by any ray; dropped by default)"),
        keep_hidden: bool = typer.Option(False, "--keep-hidden", help="keep connected components that no camera of the "
                                         "scene sees (shells inside the solid; dropped by default)"),
        colors: bool = typer.Option(True, "--colors/--no-colors", help="vertex colours from the colour network"),
        uncertainty: bool = typer.Option(True, "--uncertainty/--no-uncertainty", help="per-vertex SDF variance property"),
        margin: float = typer.Option(2.0, "--margin", help="narrow-band safety factor on the Lipschitz bound (>= 1)"),
        device: str = typer.Option("auto", "--device", help="auto, cpu or cuda"),
        output: Optional[Path] = typer.Option(None, "-o", "--output", help="output .ply (with SDF variance), .obj, .glb, .off or "
                                              ".stl, by suffix [default: RUN/mesh.ply]"),
        force: bool = typer.Option(False, "--force", help="overwrite an output file that neudon mesh did not write"),
        target_faces: int = typer.Option(0, "--target-faces", "--simplify", help="decimate to about this many faces (quadric edge "
                                         "collapse; colours and variance are read again at the kept vertices) [default: "
                                         "0, no decimation]"),
        textured: bool = typer.Option(False, "--textured", help="bake the colour field into a UV texture (xatlas); "
                                      "writes .obj + .mtl + .png, or .glb with the texture inside"),
        texture_size: int = typer.Option(2048, "--texture-size", help="texture atlas size in texels per side (about)"),
    ) -> None:
        from neudon_core.mesh.options import parse_bounds, parse_positive_int
        from neudon_core.mesh.runs import mesh_run

        if target_faces < 0:
            from neudon_core.errors import ConfigError

            raise ConfigError(f"--target-faces must be >= 0 (0: no decimation), got {target_faces}")
        if not 16 <= texture_size <= 16384:
            from neudon_core.errors import ConfigError

            raise ConfigError(f"--texture-size must be within 16..16384 texels, got {texture_size}")
        opts = dict(
            res=parse_positive_int(res, "--res"),
            block=parse_positive_int(block, "--block"),
            bounds=parse_bounds(bounds),
            keep_largest=keep_largest,
            colors=colors,
            **({"roi": "box"} if keep_outside else {}),
            uncertainty=uncertainty,
            margin=margin,
        )
        out, result = mesh_run(run, output=output, device=device, keep_hidden=keep_hidden, force=force,
                               target_faces=target_faces, textured=textured, texture_size=texture_size, **opts)
        s = result.stats
        results.print(
            _summary(
                f"mesh {s['res']}^3 -> {out}",
                [
                    ("vertices", f"{s['vertices']:,}"),
                    ("faces", f"{s['faces']:,}"),
                    ("faces outside the unit sphere (dropped)", f"{s.get('faces_outside_roi', 0):,}"),
                    ("faces no camera sees (dropped)", f"{s.get('faces_hidden', 0):,}"),
                    *([("faces before decimation", f"{s['faces_before_decimation']:,}")] if "faces_before_decimation" in s else []),
                    *([("texture", f"{s['texture']} texels, {100 * s['texture_coverage']:.0f}% inside charts")] if "texture" in s else []),
                    ("SDF samples", f"{s['sdf_samples']:,} ({100 * s['sdf_samples'] / s['dense_samples']:.3f}% of dense)"),
                    ("blocks with surface", f"{s['blocks_with_surface']} / {s['blocks_total']}"),
                    ("time", f"{s['seconds']:.1f} s"),
                    ("peak memory (RSS)", f"{s['peak_rss_mb'] / 1024:.2f} GiB"),
                    *([("peak CUDA memory", f"{s['peak_cuda_mb'] / 1024:.2f} GiB")] if "peak_cuda_mb" in s else []),
                ],
            )
        )

    @bench.command("mesh", help="Narrow-band meshing: time + peak RSS at --res, and speed-up vs dense at --compare-res.")
    def bench_mesh_cmd(
        run: Optional[Path] = typer.Option(None, "--run", show_default='none: --field', help="a trained run (implies --field run)"),
        field: str = typer.Option("neural", "--field", help="neural (stand-in fitted to spot.ply) | sphere | torus | box | run"),
        res: str = typer.Option("2048", "--res", metavar="INT"),
        compare_res: str = typer.Option("512", "--compare-res", metavar="INT"),
        block: str = typer.Option("128", "--block", metavar="INT"),
        margin: float = typer.Option(2.0, "--margin"),
        fit_seconds: float = typer.Option(90.0, "--fit-seconds", help="fitting budget of the neural stand-in"),
        device: str = typer.Option("auto", "--device"),
        json_out: Optional[Path] = typer.Option(None, "-o", "--output", "--json", show_default='none', help="write the full report here"),
    ) -> None:
        from neudon_core.atomic import write_json
        from neudon_core.bench.mesh import MeshBenchConfig, run_mesh_bench
        from neudon_core.mesh.options import parse_positive_int

        cfg = MeshBenchConfig(
            field="run" if run is not None else field,
            run=str(run) if run is not None else None,
            res=parse_positive_int(res, "--res"),
            compare_res=parse_positive_int(compare_res, "--compare-res"),
            block=parse_positive_int(block, "--block"),
            margin=margin,
            fit_seconds=fit_seconds,
            device=device,
        )
        rep = run_mesh_bench(cfg)
        hi, c = rep["high"]["narrow"], rep["compare"]
        ag = c.get("agreement", {})
        t = Table(title=f"neudon bench mesh ({cfg.field}, {hi['device']})")
        for col in ("measure", "value", "target"):
            t.add_column(col)
        ok = lambda b: "[green]ok[/]" if b else "[red]missed[/]"  # noqa: E731
        tg = rep["targets"]
        t.add_row(f"narrow band {cfg.res}^3 time", f"{hi['seconds']:.1f} s", f"< 600 s {ok(tg['high_res_under_10_min'])}")
        t.add_row(f"narrow band {cfg.res}^3 peak RSS", f"{hi['peak_rss_mb'] / 1024:.2f} GiB", f"< 6 GiB {ok(tg['high_res_peak_rss_under_6_gib'])}")
        t.add_row(f"{cfg.res}^3 vertices / faces", f"{hi['vertices']:,} / {hi['faces']:,}", "")
        t.add_row(f"{cfg.res}^3 SDF samples", f"{hi['sdf_samples']:,} ({100 * hi['sdf_samples'] / hi['dense_samples']:.2f}% of dense)", "")
        t.add_row(f"{cfg.compare_res}^3 narrow band", f"{c['narrow']['seconds']:.1f} s", "")
        t.add_row(f"{cfg.compare_res}^3 dense blockwise", f"{c['dense']['seconds']:.1f} s", "")
        t.add_row(f"{cfg.compare_res}^3 speed-up", f"{rep['speedup_vs_dense']:.1f}x", f">= 10x {ok(tg['compare_speedup_at_least_10x'])}")
        if ag:
            t.add_row(f"{cfg.compare_res}^3 narrow vs dense mesh", f"Chamfer {ag['chamfer_voxels']:.2e} vox, max {ag['max_voxels']:.2e} vox", f"faces {ag['faces_narrow']:,} vs {ag['faces_dense']:,}")
        if "fit" in rep:
            t.add_row("stand-in fit", f"{rep['fit']['fit_steps']} steps, L1 {rep['fit']['fit_l1']:.4f}", "")
        results.print(t)
        if json_out is not None:
            write_json(json_out, rep)
            console.print(f"report: {json_out}")
