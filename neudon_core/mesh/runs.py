"""Open a trained run as a SurfaceField (the mesher itself never imports training code)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..atomic import check_free_space
from ..errors import InputError
from ..runs import check_run


def load_run_field(run_dir: str | Path, device: torch.device) -> tuple[Any, Any]:
    """(field, scene) of a run folder; clear one-line errors for a missing folder or checkpoint."""
    run_dir = check_run(run_dir)
    try:
        from ..checkpoint import load_surface_field
    except ImportError as e:
        raise InputError(f"{run_dir}: cannot load the trained model: this version has no checkpoint loader ({e})") from None
    return load_surface_field(run_dir, device)


VARIANCE_NOTE = "sdf_variance: SDF variance beta_f^2 in world units squared"


def check_mesh_output(out: Path, force: bool = False, textured: bool = False) -> None:
    """Before any work: a mesh suffix, a writable folder, and an existing file replaced only if neudon wrote it
    (or force). A textured OBJ also writes OUT.mtl and OUT.png: those count as its own only beside our OBJ."""
    if out.exists() and out.is_dir():
        raise InputError(f"{out}: output path is a folder, expected a .ply file name")
    from .export import FORMATS, MARKED

    if out.suffix.lower() not in FORMATS:
        raise InputError(f"{out}: neudon mesh writes {', '.join(FORMATS)}; name the output with one of them")
    if textured and out.suffix.lower() not in (".obj", ".glb"):
        raise InputError(f"{out}: --textured writes .obj (with .mtl and .png beside it) or .glb; name the output with one of them")
    ours = False
    if out.is_file():
        try:
            head = out.open("rb").read(4096) if out.suffix.lower() in MARKED else b""
        except OSError:
            head = b""
        ours = b"neudon mesh" in head
        if not ours and not force:
            raise InputError(f"{out}: exists and was not written by neudon mesh; refusing to overwrite it (pass --force)")
    if textured and out.suffix.lower() == ".obj" and not ours and not force:
        for side in (out.with_suffix(".mtl"), out.with_suffix(".png")):
            if side.exists():
                raise InputError(f"{side}: a textured OBJ writes this file and it exists already; refusing to "
                                 "overwrite it (pass --force, or choose another name)")
    _check_writable(out.parent)


def _check_writable(folder: Path) -> None:
    """A read-only or impossible output folder fails now (OSError: one line, exit 3), not after the meshing."""
    import os
    import tempfile

    folder.mkdir(parents=True, exist_ok=True)
    fd, probe = tempfile.mkstemp(prefix=".neudon-write-probe-", dir=folder)
    os.close(fd)
    os.unlink(probe)


def mesh_file_bytes(ext: str, n_vertices: int, n_faces: int, textured: bool = False, texture_size: int = 0) -> int:
    """About how many bytes a mesh file takes: binary PLY exact but for its header (xyz float32, rgb, variance;
    a count byte and three int32 a face); text formats at their usual digits; a texture as raw RGB."""
    per_v, per_f = {".ply": (19, 13), ".glb": (20, 12), ".stl": (0, 150), ".off": (30, 25), ".obj": (45, 30)}.get(ext, (45, 30))
    extra = 3 * texture_size * texture_size + 24 * n_faces if textured else 0  # texture + uv per corner
    return 1024 + per_v * n_vertices + per_f * n_faces + extra


def world_variance(variance, scale: float):
    """beta_f^2 of the normalised frame in world units: distances scale by 1/scale, variances by scale^-2."""
    return (variance.astype("float64") / float(scale) ** 2).astype("float32")


def mesh_run(
    run_dir: str | Path,
    output: str | Path | None = None,
    device: str | None = None,
    progress: bool = True,
    keep_hidden: bool = False,
    force: bool = False,
    target_faces: int = 0,
    textured: bool = False,
    texture_size: int = 2048,
    **mesh_options: Any,
) -> tuple[Path, Any]:
    """Mesh a trained run into a world-frame mesh file (default RUN/mesh.ply); -> (path, MeshResult).

    Connected components that no camera of the scene sees are dropped unless `keep_hidden`
    (mesh.visibility says why); `target_faces` > 0 decimates, and the attributes are then read from the
    field at the decimated vertices; `textured` bakes the colours into a UV texture (mesh.texture) instead."""
    from ..device import pick_device
    from ..runs import MESH
    from .attributes import vertex_attributes
    from .export import decimate, write_mesh
    from .narrowband import NoSurfaceError, extract_mesh

    run_dir = check_run(run_dir)
    out = Path(output) if output is not None else run_dir / MESH
    check_mesh_output(out, force, textured)
    field, scene = load_run_field(run_dir, pick_device(device))
    if "roi" not in mesh_options:  # rays of objects and outdoor foregrounds stay inside the unit sphere
        mesh_options["roi"] = "box" if getattr(scene, "kind", "object") == "indoor" else "sphere"
    want = {"colors": mesh_options.get("colors", True), "uncertainty": mesh_options.get("uncertainty", True)}
    if textured:  # the texture holds the colour; OBJ and GLB have no variance property
        want = {"colors": False, "uncertainty": False}
    if target_faces > 0 or textured:  # attributes after decimation, at the vertices that remain
        mesh_options.update(colors=False, uncertainty=False)
    try:
        result = extract_mesh(field, progress=progress, **mesh_options)
    except NoSurfaceError as e:
        raise NoSurfaceError(f"{run_dir}: {e}") from None
    nz = scene.normalization
    world = nz.to_world(result.vertices)
    result.stats["faces_hidden"] = 0
    if not keep_hidden:
        world = _drop_hidden(world, result, [f.camera for f in getattr(scene, "frames", [])])
    if target_faces > 0:
        result.stats["faces_before_decimation"] = int(len(result.faces))
        if len(result.faces) > target_faces:
            result.vertices, result.faces = decimate(result.vertices, result.faces, target_faces)
            world = nz.to_world(result.vertices)
        result.colors, result.variance = vertex_attributes(field, result.vertices, progress=progress, **want)
        result.stats["vertices"], result.stats["faces"] = int(len(result.vertices)), int(len(result.faces))
    comment = f"neudon mesh of {run_dir.name}, world frame"
    check_free_space(out, mesh_file_bytes(out.suffix.lower(), len(world), len(result.faces), textured,
                                          texture_size), "the mesh")
    if textured:
        from .texture import bake_texture, write_textured

        tex = bake_texture(field, result.vertices, result.faces, size=texture_size, progress=progress)
        result.stats.update(texture=f"{tex.image.shape[1]}x{tex.image.shape[0]}", texture_coverage=tex.coverage)
        write_textured(out, world, tex, comment + ", colours in the texture")
        result.stats["output"] = str(out)
        return out, result
    variance = None if result.variance is None else world_variance(result.variance, nz.scale)
    if variance is not None:
        comment += f"; {VARIANCE_NOTE} (normalised-frame variance x {1.0 / nz.scale**2:.6g})"
    write_mesh(out, world, result.faces, result.colors, variance, comment=comment)
    result.stats["output"] = str(out)
    return out, result


def _drop_hidden(world, result: Any, cameras: list) -> Any:
    """Remove the hidden components from `result` (in place) and return the kept world vertices."""
    from .components import compact
    from .visibility import hidden_faces

    hidden = hidden_faces(world, result.faces, cameras)
    result.stats["faces_hidden"] = int(hidden.sum())
    if not hidden.any():
        return world
    used, result.faces = compact(len(world), result.faces, ~hidden)
    result.vertices = result.vertices[used]
    if result.colors is not None:
        result.colors = result.colors[used]
    if result.variance is not None:
        result.variance = result.variance[used]
    result.stats["vertices"], result.stats["faces"] = int(used.sum()), int(len(result.faces))
    return world[used]
