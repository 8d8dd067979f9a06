"""Open a trained run as a SurfaceField (the mesher itself never imports training code)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..errors import InputError
from ..runs import check_run


def load_run_field(run_dir: str | Path, device: torch.device) -> tuple[Any, Any]:
    """(field, scene) of a run folder; clear one-line errors for a missing folder or checkpoint."""
    run_dir = check_run(run_dir)
    try:
        from ..train.checkpoint import load_surface_field
    except ImportError as e:
        raise InputError(f"{run_dir}: cannot load the trained model: this version has no checkpoint loader ({e})") from None
    return load_surface_field(run_dir, device)


VARIANCE_NOTE = "sdf_variance: SDF variance beta_f^2 in world units squared"


def world_variance(variance, scale: float):
    """beta_f^2 of the normalised frame in world units: distances scale by 1/scale, variances by scale^-2."""
    return (variance.astype("float64") / float(scale) ** 2).astype("float32")


def mesh_run(
    run_dir: str | Path,
    output: str | Path | None = None,
    device: str | None = None,
    progress: bool = True,
    **mesh_options: Any,
) -> tuple[Path, Any]:
    """Mesh a trained run into a world-frame PLY (default RUN/mesh.ply); -> (path, MeshResult)."""
    from ..device import pick_device
    from ..runs import MESH
    from .narrowband import NoSurfaceError, extract_mesh
    from .ply import write_ply

    run_dir = check_run(run_dir)
    out = Path(output) if output is not None else run_dir / MESH
    if out.exists() and out.is_dir():
        raise InputError(f"{out}: output path is a folder, expected a .ply file name")
    field, scene = load_run_field(run_dir, pick_device(device))
    if "roi" not in mesh_options:  # rays of objects and outdoor foregrounds stay inside the unit sphere
        mesh_options["roi"] = "box" if getattr(scene, "kind", "object") == "indoor" else "sphere"
    try:
        result = extract_mesh(field, progress=progress, **mesh_options)
    except NoSurfaceError as e:
        raise NoSurfaceError(f"{run_dir}: {e}") from None
    nz = scene.normalization
    world = nz.to_world(result.vertices)
    variance = None if result.variance is None else world_variance(result.variance, nz.scale)
    comment = f"neudon mesh of {run_dir.name}, world frame"
    if variance is not None:
        comment += f"; {VARIANCE_NOTE} (normalised-frame variance x {1.0 / nz.scale**2:.6g})"
    write_ply(out, world, result.faces, result.colors, variance, comment=comment)
    result.stats["output"] = str(out)
    return out, result
