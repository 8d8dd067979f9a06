"""`neudon bench nerf SCENE`: a plain radiance field on the SDF fit's budget, as the capture's held-out reference."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from neudon_cli.helptext import ProfileName

from neudon_core.progress import console, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @bench.command("nerf", help="Fit a density field (no SDF) with the same rays, samples, grid, background model, "
                                "schedule and held-out views as `neudon fit`, and report its held-out PSNR: the "
                                "reference a capture's SDF PSNR is read against (what the photos allow).")
    def bench_nerf_cmd(
        scene: Path = typer.Argument(..., help="a scene folder (neudon prepare)"),
        out: Path = typer.Option(Path("bench-nerf"), "-o", "--output", "--out", help="where nerf.json and nerf.png go"),
        profile: ProfileName = typer.Option("cpu", "--profile"),
        iters: Optional[int] = typer.Option(None, "--iters", help="iterations [default: the profile's]"),
        set_: List[str] = typer.Option([], "--set", show_default='none', help="config override (key=value), as for fit"),
        device: Optional[str] = typer.Option(None, "--device", show_default='auto'),
    ) -> None:
        from rich.table import Table

        from neudon_core.atomic import write_json, write_with
        from neudon_core.bench.radiance import fit_reference, stack_pictures
        from neudon_core.device import pick_device
        from neudon_core.method.config import resolve_config
        from neudon_core.progress import make_progress
        from neudon_core.scene.model import Scene

        sc = Scene.load(scene)
        cfg = resolve_config("baseline", profile, iters, list(set_))
        dev = pick_device(device)
        with make_progress() as bar:
            task = bar.add_task("density field", total=cfg.train.iters, status="")
            res = fit_reference(sc, cfg, dev, on_step=lambda k, n: bar.update(task, completed=k))
        t = Table(title=f"neudon bench nerf: {scene}")
        for c in ("view", "image", "held-out PSNR", "in masks"):
            t.add_column(c, justify="left" if c in ("view", "image") else "right")
        for v in res.views:
            pm = v.get("psnr_mask")
            t.add_row(str(v["frame"]), v["name"], f"{v['psnr']:.2f}", "" if pm is None else f"{pm:.2f}")
        t.add_row("mean", "", f"{res.psnr:.2f}", "" if res.psnr_mask is None else f"{res.psnr_mask:.2f}")
        results.print(t)
        console.print(f"{res.iters} iterations, {res.s_per_it:.3f} s/it ({res.wall_s / 60:.1f} min) on {dev}; "
                      f"training-batch PSNR at the end {res.train_psnr:.2f}; background: {res.background}")
        out.mkdir(parents=True, exist_ok=True)
        info = {k: getattr(res, k) for k in ("views", "psnr", "psnr_mask", "train_psnr", "iters", "s_per_it",
                                             "wall_s", "size", "background")}
        info.update(scene=str(scene), profile=profile, overrides=list(set_), device=str(dev))
        write_json(out / "nerf.json", info)
        if res.pictures:
            import cv2

            pic = stack_pictures(res.pictures)[..., ::-1]  # photo | render, one held-out view a row
            write_with(out / "nerf.png", lambda p: cv2.imwrite(str(p), pic))
        console.print(f"wrote {out / 'nerf.json'}" + (f" and {out / 'nerf.png'}" if res.pictures else ""))

