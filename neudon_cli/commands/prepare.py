"""`neudon prepare`: photos (SfM) or an existing dataset (`--from KIND`) -> a scene folder."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

import numpy as np
import typer
from rich.table import Table

from neudon_cli.helptext import AppearanceName, BgModelName, FormatName, KindName
from neudon_core.progress import results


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
    nd = sum(f.depth is not None for f in scene.frames)
    if nd:
        t.add_row("depth maps", f"{nd} (priors for fit --priors depth)")
    if scene.background is not None:
        t.add_row("background model", scene.background)
    if scene.appearance is not None:
        t.add_row("appearance", "a code per image" if scene.appearance == "codes" else "one for all images")
    c = scene.frames[0].camera
    t.add_row("first camera", f"{c.width}x{c.height}, f {c.fx:.1f} px")
    nz = scene.normalization
    t.add_row("kind", scene.kind)
    t.add_row(
        "normalisation",
        f"centre ({nz.center[0]:.4g}, {nz.center[1]:.4g}, {nz.center[2]:.4g}), scale {nz.scale:.4g}"
        f" (radius {1.0 / nz.scale:.4g} world units)",
    )
    t.add_row("region of interest", _roi_origin(scene))
    if scene.gt_mesh:
        t.add_row("gt mesh", scene.gt_mesh)
    return t


def _roi_origin(scene) -> str:
    """Say what the box or sphere was fitted to: a room's extent is not where its cameras are."""
    src = scene.source
    if "region_of_interest" in src:
        return str(src["region_of_interest"])
    pts = "triangulated points" if "triangulated" in str(src.get("points_from", "")) else "sparse points"
    has = bool(src.get("num_points"))
    if scene.kind == "indoor":
        return f"box of the {pts} and the cameras (robust percentiles per axis)" if has else "box of the cameras grown by a quarter"
    if scene.kind == "outdoor":
        return f"sphere around what the cameras orbit ({pts})" if has else "sphere around what the cameras orbit"
    return (f"sphere around the {pts} the views centre on, cameras outside" if has
            else "sphere where the optical axes meet, cameras outside")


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
        from_: Optional[FormatName] = typer.Option(
            None, "--from", show_default='none: structure from motion on the images', help="Read an existing format instead of running SfM: colmap, "
            "transforms (instant-ngp / nerfstudio), blender, dtu (NeuS / IDR), scannetpp, tnt."
        ),
        kind: Optional[KindName] = typer.Option(None, "--kind", show_default="per format (SfM: object)", help="Scene kind."),
        test_every: int = typer.Option(8, "--test-every", help="Hold out every N-th frame as a test view (0 = none)."),
        images: Optional[Path] = typer.Option(None, "--images", show_default="the format's own image folder", help="Image folder when not where the format expects it."),
        background: Literal["white", "black"] = typer.Option("white", "--background",
                                       help="Composite RGBA images on white or black."),
        max_image_size: int = typer.Option(1200, "--max-image-size", help="SfM: longest side for SIFT (pixels)."),
        matcher: Literal["auto", "exhaustive", "sequential"] = typer.Option("auto", "--matcher",
                                    help="SfM feature matching."),
        camera_mode: Literal["auto", "single", "per_image"] = typer.Option("auto", "--camera-mode",
                                        help="SfM: one set of intrinsics for all images or one per image."),
        camera_model: str = typer.Option("SIMPLE_RADIAL", "--camera-model", help="SfM: COLMAP camera model (OPENCV for "
                                         "phones and wide lenses; the images are undistorted to PINHOLE after)."),
        mapper: Literal["incremental", "global"] = typer.Option("incremental", "--mapper",
                                   help="SfM: incremental, or global (GLOMAP, faster on large sets)."),
        sfm_masks: Optional[Path] = typer.Option(None, "--sfm-masks", show_default='none', help="SfM: folder of <image name>.png masks; "
                                                 "features only where the mask is nonzero (people, sky, the rig)."),
        min_registered: float = typer.Option(0.5, "--min-registered", help="SfM: least share of images to register."),
        no_masks: bool = typer.Option(False, "--no-masks", help="Drop the source's masks (RGBA alpha or mask files): "
                                      "train as an unmasked capture."),
        center: Optional[str] = typer.Option(None, "--center", show_default="estimated (the summary says how)",
                                             help="Region of interest centre x,y,z in the input's world units."),
        radius: Optional[float] = typer.Option(None, "--radius", show_default='fitted to the sparse points', help="Region of interest radius in world units (objects: "
                                               "the sphere the SDF lives in; indoor: half the box side)."),
        bbox: Optional[str] = typer.Option(None, "--bbox", show_default="none", help="Region of interest as an "
                                           "axis-aligned box xmin,ymin,zmin,xmax,ymax,zmax in world units (sets "
                                           "--center and --radius: objects the sphere around it, indoor its box)"),
        force: bool = typer.Option(False, "--force", help="Replace a scene already in the output folder (a folder "
                                   "holding anything else is never written into)."),
        bg_model: Optional[BgModelName] = typer.Option(None, "--bg-model", show_default="fit decides from the scene",
                                               help="Record the background model for fit."),
        appearance: Optional[AppearanceName] = typer.Option(None, "--appearance", show_default="the reader's (DTU: none)",
                                                            help="Record for fit: a learned appearance code per image "
                                                            "(exposure, lighting changes; the paper) or none (one "
                                                            "fixed lighting)."),
    ) -> None:
        """Make a scene folder (images/, masks/, scene.json) from photos or from an existing dataset."""
        from neudon_core.scene.formats import ReaderOptions, read_scene

        from neudon_core.errors import ConfigError
        from neudon_core.scene.model import APPEARANCE_MODELS, BACKGROUND_MODELS

        if not 0.0 <= min_registered <= 1.0:  # NaN fails too
            raise ConfigError(f"--min-registered must be a share in [0, 1], got {min_registered}")
        if radius is not None and not 1e-6 <= radius <= 1e6:
            raise ConfigError(f"--radius must be in [1e-6, 1e6] world units, got {radius:g}")
        if bg_model is not None and bg_model not in BACKGROUND_MODELS:
            raise ConfigError(f"--bg-model must be one of {', '.join(BACKGROUND_MODELS)}, got {bg_model!r}")
        if appearance is not None and appearance not in APPEARANCE_MODELS:
            raise ConfigError(f"--appearance must be one of {', '.join(APPEARANCE_MODELS)}, got {appearance!r}")
        c3 = _triple(center, "--center")
        if bbox is not None:  # an axis-aligned box: its centre, and the radius that holds it for the scene's kind
            if c3 is not None or radius is not None:
                raise ConfigError("--bbox sets the centre and the radius: give it alone, or --center / --radius")
            vals = [v.strip() for v in bbox.split(",")]
            try:
                lo_hi = [float(v) for v in vals]
            except ValueError:
                lo_hi = []
            if len(lo_hi) != 6 or not all(np.isfinite(lo_hi)) or any(lo_hi[i + 3] <= lo_hi[i] for i in range(3)):
                raise ConfigError(f"--bbox {bbox!r}: expected xmin,ymin,zmin,xmax,ymax,zmax with each max > min")
            lo, hi = np.array(lo_hi[:3]), np.array(lo_hi[3:])
            c3 = tuple(float(v) for v in (lo + hi) / 2)
            half = (hi - lo) / 2
            radius = float(half.max() if kind == "indoor" else np.linalg.norm(half))  # box side / enclosing sphere
        opts = ReaderOptions(kind=kind, test_every=test_every, background=background, images=images,
                             masks=not no_masks, bg_model=bg_model, appearance=appearance,
                             center=c3, radius=radius)
        if from_ is not None:
            scene = read_scene(from_, path, output, opts, force=force)
            results.print(_summary(scene))
            return
        from neudon_core.sfm.prepare import SfmConfig, prepare

        cfg = SfmConfig(
            max_image_size=max_image_size, matcher=matcher, camera_mode=camera_mode, min_registered_fraction=min_registered,
            camera_model=camera_model.upper(), mapper=mapper, masks=sfm_masks,
        )
        scene, rep = prepare(path, output, cfg, opts, force=force)
        results.print(_summary(scene, rep))
