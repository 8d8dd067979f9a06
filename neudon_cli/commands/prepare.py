"""`neudon prepare`: photos (SfM) or an existing dataset (`--from KIND`) -> a scene folder."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from neudon_core.progress import console


def _summary(scene, rep=None) -> Table:
    t = Table(title=f"scene {scene.root}", show_header=False)
    t.add_column(style="bold")
    t.add_column()
    n = len(scene.frames)
    if rep is not None:
        t.add_row("images registered", f"{rep.registered} / {rep.images_total}")
        t.add_row("mean reprojection error", f"{rep.mean_reprojection_error:.3f} px")
        t.add_row("sparse points", f"{rep.points:,}")
        t.add_row("matcher", rep.matcher)
        t.add_row("time", ", ".join(f"{k} {v:.0f}s" for k, v in rep.seconds.items()))
    else:
        t.add_row("reader", str(scene.source.get("reader", "?")))
        if "num_points" in scene.source:
            t.add_row("sparse points", f"{scene.source['num_points']:,}")
    t.add_row("frames (train / test)", f"{n} ({len(scene.split_indices('train'))} / {len(scene.split_indices('test'))})")
    t.add_row("masks", "yes" if any(f.mask for f in scene.frames) else "no")
    if scene.background is not None:
        t.add_row("background model", scene.background)
    c = scene.frames[0].camera
    t.add_row("first camera", f"{c.width}x{c.height}, f {c.fx:.1f} px")
    nz = scene.normalization
    t.add_row("kind", scene.kind)
    t.add_row(
        "normalisation",
        f"centre ({nz.center[0]:.4g}, {nz.center[1]:.4g}, {nz.center[2]:.4g}), scale {nz.scale:.4g}"
        f" (radius {1.0 / nz.scale:.4g} world units)",
    )
    if scene.gt_mesh:
        t.add_row("gt mesh", scene.gt_mesh)
    return t


def _triple(text: Optional[str], what: str):
    if text is None:
        return None
    from neudon_core.errors import ConfigError

    try:
        vals = tuple(float(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3:
        raise ConfigError(f"{what} must be three numbers x,y,z, got {text!r}")
    return vals


def register(app: typer.Typer, bench: typer.Typer) -> None:
    @app.command("prepare")
    def prepare_cmd(
        path: Path = typer.Argument(..., help="Image folder (SfM), or the dataset with --from."),
        output: Path = typer.Option(..., "-o", "--output", help="Scene folder to write."),
        from_: Optional[str] = typer.Option(
            None, "--from", help="Read an existing format instead of running SfM: colmap, transforms (instant-ngp /"
            " nerfstudio), blender, dtu (NeuS / IDR), scannetpp, tnt."
        ),
        kind: Optional[str] = typer.Option(None, "--kind", help="object | indoor | outdoor (default per format)."),
        test_every: int = typer.Option(8, "--test-every", help="Hold out every N-th frame as a test view (0 = none)."),
        images: Optional[Path] = typer.Option(None, "--images", help="Image folder when not where the format expects it."),
        background: str = typer.Option("white", "--background", help="Composite RGBA images on white or black."),
        max_image_size: int = typer.Option(1200, "--max-image-size", help="SfM: longest side for SIFT (pixels)."),
        matcher: str = typer.Option("auto", "--matcher", help="SfM: exhaustive | sequential | auto."),
        camera_mode: str = typer.Option("auto", "--camera-mode", help="SfM: auto | single | per_image intrinsics."),
        camera_model: str = typer.Option("SIMPLE_RADIAL", "--camera-model", help="SfM: COLMAP camera model (OPENCV for "
                                         "phones and wide lenses; the images are undistorted to PINHOLE after)."),
        mapper: str = typer.Option("incremental", "--mapper", help="SfM: incremental | global (GLOMAP, faster on large sets)."),
        sfm_masks: Optional[Path] = typer.Option(None, "--sfm-masks", help="SfM: folder of <image name>.png masks; "
                                                 "features only where the mask is nonzero (people, sky, the rig)."),
        min_registered: float = typer.Option(0.5, "--min-registered", help="SfM: least share of images to register."),
        no_masks: bool = typer.Option(False, "--no-masks", help="Drop the source's masks (RGBA alpha or mask files): "
                                      "train as an unmasked capture."),
        center: Optional[str] = typer.Option(None, "--center", help="Region of interest centre x,y,z in the input's world "
                                             "units (default: estimated; see the summary's normalisation)."),
        radius: Optional[float] = typer.Option(None, "--radius", help="Region of interest radius in world units (objects: "
                                               "the sphere the SDF lives in; indoor: half the box side)."),
        force: bool = typer.Option(False, "--force", help="Replace a scene already in the output folder (a folder "
                                   "holding anything else is never written into)."),
        bg_model: Optional[str] = typer.Option(None, "--bg-model", help="Record the background model for fit: none | "
                                               "constant | nerf++ (default: fit decides from the scene)."),
    ) -> None:
        """Make a scene folder (images/, masks/, scene.json) from photos or from an existing dataset."""
        from neudon_core.scene.readers import ReaderOptions, read_scene

        from neudon_core.errors import ConfigError
        from neudon_core.scene.model import BACKGROUND_MODELS

        if bg_model is not None and bg_model not in BACKGROUND_MODELS:
            raise ConfigError(f"--bg-model must be one of {', '.join(BACKGROUND_MODELS)}, got {bg_model!r}")
        opts = ReaderOptions(kind=kind, test_every=test_every, background=background, images=images,
                             masks=not no_masks, bg_model=bg_model, center=_triple(center, "--center"), radius=radius)
        if from_ is not None:
            scene = read_scene(from_, path, output, opts, force=force)
            console.print(_summary(scene))
            return
        from neudon_core.scene.prepare import SfmConfig, prepare

        cfg = SfmConfig(
            max_image_size=max_image_size, matcher=matcher, camera_mode=camera_mode, min_registered_fraction=min_registered,
            camera_model=camera_model.upper(), mapper=mapper, masks=sfm_masks,
        )
        scene, rep = prepare(path, output, cfg, opts, force=force)
        console.print(_summary(scene, rep))
