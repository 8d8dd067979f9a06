"""`neudon fit SCENE`: train the two-stage uncertainty-aware SDF (thin shell over neudon_core.train.fit)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from neudon_cli.helptext import ProfileName, preset_help, preset_metavar
from neudon_core.progress import console, results


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("fit", help="Train the uncertainty-aware neural SDF on a scene folder (both stages in one run).")
    def fit_cmd(
        scene: Path = typer.Argument(..., help="scene folder (with scene.json)"),
        out: Optional[Path] = typer.Option(None, "-o", "--output", "--out", show_default="runs/<scene>-<preset>", help="run folder"),
        preset: Optional[str] = typer.Option(None, "--preset", "-p", metavar=preset_metavar(), show_default="neudonatello", help=preset_help()),
        profile: Optional[ProfileName] = typer.Option(None, "--profile", show_default="paper on CUDA (--device, or auto with a GPU), else cpu",
                                              help="paper (GPU) or cpu"),
        iters: Optional[int] = typer.Option(None, "--iters", "-n", show_default="the profile's (cpu 4700, paper 300000)", help="iterations (schedules scale with it); with "
                                            "--resume alone: lengthen the run, a finished one too"),
        set_: List[str] = typer.Option([], "--set", show_default='none', help="config override key=value, repeatable (e.g. loss.nll=0.02)"),
        resume: bool = typer.Option(False, "--resume", help="continue the run in --out exactly where it stopped"),
        stop_at: Optional[int] = typer.Option(None, "--stop-at", show_default='none: to the end', help="stop after this step with a checkpoint"),
        device: Optional[str] = typer.Option(None, "--device", show_default='auto: cuda when present', help="cuda, cpu or auto"),
        config: Optional[Path] = typer.Option(None, "--config", show_default='none', help="a config file (a run's config.json, or YAML / JSON "
                                              "with nested or dotted keys); --preset, --profile, --iters and --set "
                                              "override it"),
        downscale: Optional[int] = typer.Option(None, "--downscale", show_default='the profile: cpu keeps the long side <= 512 px', help="train on images shrunk by this integer "
                                                "factor (= --set train.downscale=N; the cpu profile picks one itself)"),
        priors: Optional[str] = typer.Option(None, "--priors", show_default='none: RGB only', help="use the scene's depth maps as a prior: 'depth' "
                                             "(MonoSDF's scale-and-shift-invariant loss, weight 0.1), 'depth,normal' "
                                             "(also MonoSDF's normal loss, weight 0.05, on the depth maps' local "
                                             "planes); the run then says 'uses depth priors' and is not RGB-only"),
        eval_: Optional[str] = typer.Option(None, "--eval", metavar="<none|end|every:N>", show_default="end", help="held-out views: "
                                            "'end' renders them once after training, 'none' skips "
                                            "that, 'every:N' also every N steps (log.jsonl and TensorBoard)"),
        show_config: bool = typer.Option(False, "--show-config", help="print the resolved config (profile -> preset "
                                         "-> --config -> --set; with --resume the run's) and exit without training"),
        tensorboard: bool = typer.Option(True, "--tensorboard/--no-tensorboard", help="write TensorBoard scalars and "
                                         "previews into RUN/tensorboard (watch with: tensorboard --logdir RUN)"),
    ) -> None:
        from neudon_core.scene.model import Scene
        from neudon_core.train import fit, resolve_config

        if downscale is not None:
            if downscale < 1:
                from neudon_core.errors import ConfigError

                raise ConfigError(f"--downscale must be a positive integer, got {downscale}")
            set_ = [*set_, f"train.downscale={downscale}"]
        if eval_ is not None:
            from neudon_core.method.config import eval_overrides

            set_ = [*eval_overrides(eval_), *set_]
        if priors is not None:
            from neudon_core.method.config import prior_overrides

            set_ = [*prior_overrides(priors), *set_]

        Scene.load(scene)  # a scene that fails validation stops here, before anything is printed or written
        run_dir = out or Path("runs") / f"{scene.resolve().name}-{preset or 'neudonatello'}"
        file_values = None
        if config is not None:
            from neudon_core.method.config import load_config_file

            file_values = load_config_file(config)
            preset = preset or file_values.get("preset")
            profile = profile or file_values.get("profile")
        explicit = preset is not None or profile is not None or iters is not None or bool(set_) or config is not None
        extend_to = None
        if resume and iters is not None and not (preset or profile or set_ or config is not None):
            explicit, extend_to = False, iters  # --resume --iters N alone: lengthen the run (a finished one too)
        from neudon_core.runs import CONFIG

        if resume and explicit and not (preset or profile or config is not None) and (run_dir / CONFIG).is_file():
            from neudon_core.method.config import Config

            saved = Config.load(run_dir / CONFIG)  # --resume --set / --eval: on top of the run's own config
            preset, profile, file_values = saved.preset, saved.profile, saved.to_dict()
        if profile is None and device is not None:
            from neudon_core.method.config import default_profile

            profile = default_profile(device)  # --device cpu on a GPU machine: the cpu profile
        cfg = (resolve_config(preset or "neudonatello", profile, iters, list(set_), file_values,
                              str(config) if config is not None else "the run's config.json")
               if (explicit or not resume) else None)
        if show_config:
            import json

            from neudon_core.method.config import Config

            if cfg is None:  # --resume alone: the run's own config
                cfg = Config.load(run_dir / CONFIG)
            print(json.dumps(cfg.to_dict(), indent=2))
            return

        def header(c, step: int, dev: str, info: dict) -> None:
            console.print(f"[bold]fit[/] {scene} -> {run_dir}  preset [cyan]{c.preset}[/]  profile [cyan]{c.profile}[/]  "
                          f"{c.train.iters} iterations from step {step}, {c.train.rays} rays, {dev}", highlight=False)
            console.print(f"images {info['images']}; background [cyan]{c.render.background}[/]: {info['background']}",
                          highlight=False)
            if "appearance" in info:
                console.print(f"appearance: {info['appearance']}", highlight=False)
            if "capacity" in info:
                console.print(f"capacity: {info['capacity']}", highlight=False)
            if "masks" in info:
                console.print(f"masks: {info['masks']}", highlight=False)
            if info.get("extended"):
                console.print(info["extended"], highlight=False)
            if info.get("multiview"):
                console.print(f"multi-view terms: {info['multiview']}", highlight=False)
            if info.get("manhattan"):
                console.print(f"Manhattan prior: {info['manhattan']}", highlight=False)
            if info.get("init"):
                console.print(f"starting shape: {info['init']}", highlight=False)
            if info.get("hint"):
                console.print(f"[yellow]hint[/]: {info['hint']}", highlight=False)
            console.print(info.get("monitor", f"watch it: tensorboard --logdir {run_dir}"), highlight=False)
            if info.get("priors"):
                console.print(f"[bold yellow]uses {' and '.join(info['priors'])} priors[/] (not an RGB-only result)",
                              highlight=False)

        res = fit(scene, run_dir, cfg, resume=resume, stop_at=stop_at, device=device, on_start=header, extend_to=extend_to,
                  tensorboard=tensorboard)
        t = Table(title=f"neudon fit: {res.status}")
        t.add_column("run")
        t.add_column("step", justify="right")
        t.add_column("s/it", justify="right")
        t.add_column("wall", justify="right")
        t.add_column("held-out PSNR", justify="right")
        t.add_column("train PSNR (last batch)", justify="right")
        psnr = "-" if res.psnr_test is None else f"{res.psnr_test:.2f} dB"
        if res.psnr_mask is not None:
            psnr += f" ({res.psnr_mask:.2f} in masks)"
        last = res.last.get("psnr")
        t.add_row(str(run_dir), str(res.step), f"{res.s_per_it:.3f}", f"{res.wall_s:.0f} s", psnr,
                  "-" if last is None else f"{last:.2f} dB")
        results.print(t)
        for w in res.warnings:
            console.print(f"[yellow]warning:[/] {w}", highlight=False)
