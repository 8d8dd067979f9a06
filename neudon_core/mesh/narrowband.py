"""Narrow-band marching cubes: evaluate the SDF only where the zero level set can be.

Why: a dense 2048^3 grid is 8.6e9 samples (32 GiB as float32). A surface touches only ~1e7 of the fine
cells, so we evaluate a coarse grid of cell centres, keep the cells whose |f(centre)| is small enough that
the surface may pass through them (|f| <= margin * half-diagonal; margin > 1 covers networks that are not
exactly 1-Lipschitz), split those into 8 children and repeat down to 2x2x2-cell bricks, whose grid corners
are the only samples marching cubes reads.

Marching cubes (scikit-image, Lewiner) runs per block of `block`^3 cells on a (block+1)^3 sample array
with a cell mask, so cells whose corners were never evaluated are skipped. Blocks share their seam samples;
every output vertex is keyed by the global grid edge it lies on, so seam vertices of neighbouring blocks
merge into one (no duplicates, no cracks) and the result equals the dense marching-cubes mesh of the same
grid whenever the band is conservative.

Grid: `res` cells per axis over `bounds` (so res+1 samples per axis; any res >= 1 works), coordinates in
the scene's normalised frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field
from typing import Any, Callable

import numpy as np
import torch

from ..errors import ConfigError, InputError
from .. import memory
from ..progress import make_progress

# the 8 child / corner offsets of a cell
SNAP = 1e-5  # grid units; below float32 resolution of a block-local coordinate
# |f| below NUDGE x the voxel size is moved out to it (sign kept, 0 counts as inside): see _nudge_zeros
NUDGE = 5e-5
OFF8 = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.int64)


class NoSurfaceError(InputError):
    """The SDF has no zero crossing inside the requested bounds."""


@dataclass
class MeshConfig:
    res: int = 2048  # cells per axis (res + 1 samples)
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]] = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    block: int = 128  # cells per block edge; a power of two lets the hierarchy start coarse
    margin: float = 2.0  # refine a cell when |f(centre)| <= margin * half-diagonal (Lipschitz safety)
    coarse_cells: int = 64  # the coarse grid has at least this many cells per axis
    batch_points: int = 2**18  # SDF evaluations per forward pass
    dense: bool = False  # evaluate every grid sample (the Neuralangelo-style baseline)
    colors: bool = True
    uncertainty: bool = True
    keep_largest: bool = False
    roi: str = "box"  # box: everything in the bounds | sphere: faces inside the unit sphere (objects)

    def validate(self) -> None:
        if not isinstance(self.res, (int, np.integer)) or isinstance(self.res, bool) or self.res < 1:
            raise ConfigError(f"mesh resolution must be a positive integer, got {self.res!r}")
        if not isinstance(self.block, (int, np.integer)) or self.block < 1:
            raise ConfigError(f"mesh block size must be a positive integer, got {self.block!r}")
        lo, hi = (np.asarray(b, dtype=np.float64) for b in self.bounds)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise ConfigError(f"mesh bounds must be two finite 3-vectors, got {self.bounds!r}")
        if not (hi > lo).all():
            raise ConfigError(f"mesh bounds must have min < max on every axis, got {self.bounds!r}")
        if not self.margin >= 1.0:
            raise ConfigError(f"narrow-band margin must be >= 1 (1 is exact for a true SDF), got {self.margin}")
        if self.batch_points < 1:
            raise ConfigError(f"batch_points must be positive, got {self.batch_points}")
        if self.roi not in ("box", "sphere"):
            raise ConfigError(f"mesh region of interest must be box or sphere, got {self.roi!r}")


@dataclass
class MeshResult:
    """A merged mesh in the normalised frame (convert with `Normalization.to_world` when writing)."""

    vertices: np.ndarray  # (V, 3) float64, normalised coordinates
    faces: np.ndarray  # (F, 3) int32, outward (counter-clockwise seen from outside)
    colors: np.ndarray | None = None  # (V, 3) uint8
    variance: np.ndarray | None = None  # (V,) float32 SDF variance beta_f^2
    stats: dict[str, Any] = dc_field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------
# evaluation


def field_device(field: Any) -> torch.device:
    dev = getattr(field, "device", None)
    if dev is not None:
        return torch.device(dev)
    params = getattr(field, "parameters", None)
    if callable(params):
        for p in params():
            return p.device
    return torch.device("cpu")


class _Evaluator:
    """Batched, gradient-free SDF evaluation of float64 numpy points; counts samples."""

    def __init__(self, field: Any, batch: int):
        self.field = field
        self.batch = int(batch)
        self.device = field_device(field)
        self.count = 0

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        out = np.empty(len(pts), dtype=np.float32)
        with torch.no_grad():
            for s in range(0, len(pts), self.batch):
                x = torch.from_numpy(np.ascontiguousarray(pts[s : s + self.batch], dtype=np.float32)).to(self.device)
                f = self.field.sdf(x).reshape(-1)
                out[s : s + len(x)] = f.float().cpu().numpy()
        self.count += len(pts)
        return out


# ---------------------------------------------------------------------------------------------------
# grid


@dataclass
class _Grid:
    lo: np.ndarray
    h: np.ndarray  # voxel size per axis
    res: int

    def points(self, idx: np.ndarray) -> np.ndarray:
        """Grid index coordinates (may be fractional) -> normalised coordinates."""
        return self.lo + np.asarray(idx, dtype=np.float64) * self.h

    def half_diag(self, cells: float) -> float:
        return 0.5 * cells * float(np.linalg.norm(self.h))


def _coarse_size(res: int, block: int, coarse_cells: int) -> int:
    """Largest power of two that divides `block` and still leaves >= coarse_cells cells per axis."""
    s = 1
    while block % (2 * s) == 0 and res / (2 * s) >= coarse_cells:
        s *= 2
    return s


def _edge_keys(v_local: np.ndarray, origin: np.ndarray, R: int) -> np.ndarray:
    """Key each marching-cubes vertex by the global grid edge it lies on (or grid point if exactly on one).

    Marching cubes puts a vertex on a grid edge: two coordinates are exact integers, the third is
    fractional. The key (axis, lower end point) is the same in both blocks sharing a seam. A vertex
    within SNAP of a grid point (an SDF sample that is exactly 0) is snapped onto it in place, so all
    blocks agree on it too.
    """
    v = v_local.astype(np.float64)
    near = np.rint(v)
    snap = np.abs(v - near) < SNAP
    v[snap] = near[snap]
    v_local[...] = v
    fl = np.floor(v)
    frac = v - fl
    nonint = frac != 0
    n_nonint = nonint.sum(axis=1)
    axis = np.argmax(frac, axis=1)  # the fractional axis (largest frac if ever several)
    base = fl.astype(np.int64) + origin[None, :]
    lin = (base[:, 0] * R + base[:, 1]) * R + base[:, 2]
    R3 = np.int64(R) ** 3
    return np.where(n_nonint == 0, 3 * R3 + lin, axis.astype(np.int64) * R3 + lin)


# ---------------------------------------------------------------------------------------------------
# extraction


def extract_mesh(
    field: Any,
    res: int = 2048,
    bounds: tuple = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)),
    block: int = 128,
    colors: bool = True,
    uncertainty: bool = True,
    keep_largest: bool = False,
    batch_points: int = 2**18,
    margin: float = 2.0,
    dense: bool = False,
    coarse_cells: int = 64,
    progress: bool = True,
    roi: str = "box",
) -> MeshResult:
    """Mesh the zero level set of `field.sdf` (any SDFField; SurfaceField for colours / variance)."""
    cfg = MeshConfig(
        res=res,
        bounds=bounds,
        block=block,
        margin=margin,
        coarse_cells=coarse_cells,
        batch_points=batch_points,
        dense=dense,
        colors=colors,
        uncertainty=uncertainty,
        keep_largest=keep_largest,
        roi=roi,
    )
    return extract_mesh_config(field, cfg, progress=progress)


def extract_mesh_config(field: Any, cfg: MeshConfig, progress: bool = True) -> MeshResult:
    """The geometry (extract_geometry), then what the field adds per vertex: colours and SDF variance."""
    cfg.validate()
    if not callable(getattr(field, "sdf", None)):
        raise ConfigError(f"{type(field).__name__} has no sdf(x) method; the mesher needs an SDFField")
    if cfg.colors and not (callable(getattr(field, "color", None)) and callable(getattr(field, "sdf_grad", None))):
        raise ConfigError(f"{type(field).__name__} has no color()/sdf_grad(); pass colors=False")
    if cfg.uncertainty and not callable(getattr(field, "variance", None)):
        raise ConfigError(f"{type(field).__name__} has no variance(); pass uncertainty=False")
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    geo = extract_geometry(field, cfg, progress=progress)

    from .attributes import vertex_attributes

    t1 = time.perf_counter()
    cols, var = vertex_attributes(field, geo.vertices, colors=cfg.colors, uncertainty=cfg.uncertainty,
                                  batch=min(cfg.batch_points, 2**16), progress=progress)
    t_total = time.perf_counter() - t0
    stats = {**geo.stats, "seconds": round(t_total, 3), "cpu_seconds": round(time.process_time() - cpu0, 3),
             "seconds_attributes": round(time.perf_counter() - t1, 3), "peak_rss_mb": round(peak_rss_mb(), 1)}
    if geo.device.type == "cuda":
        stats["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated(geo.device) / 2**20, 1)
    return MeshResult(vertices=geo.vertices, faces=geo.faces, colors=cols, variance=var, stats=stats)


@dataclass
class Geometry:
    """The zero level set as a mesh, in the bounds' (normalised) frame, and how it was found."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int32
    stats: dict[str, Any]
    device: torch.device


def extract_geometry(field: Any, cfg: MeshConfig, progress: bool = True) -> Geometry:
    """Vertices and faces of the zero level set of `field.sdf` (NeuS's extract_geometry(bounds, res,
    threshold, query) shape): a coarse pass, marching cubes per active block, seams merged."""
    from skimage.measure import marching_cubes

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    res, block = int(cfg.res), int(cfg.block)
    lo, hi = (np.asarray(b, dtype=np.float64) for b in cfg.bounds)
    grid = _Grid(lo=lo, h=(hi - lo) / res, res=res)
    R = res + 1
    ev = _Evaluator(field, cfg.batch_points)
    nb = -(-res // block)  # blocks per axis
    band = _coarse_band(ev, grid, cfg, res, block, nb)
    t_coarse = time.perf_counter() - t0
    if not band.blocks:
        _no_surface(lo, hi, res, band.fmin, band.fmax)

    parts = _BlockParts()
    prog = make_progress(transient=False) if progress else None
    task = None
    if prog is not None:
        prog.start()
        task = prog.add_task(f"mesh {res}^3", total=len(band.blocks), status="")
    try:
        for b in band.blocks:
            _mesh_block(b, ev, grid, cfg, band, parts, res, block, R, marching_cubes)
            if prog is not None:
                prog.update(task, advance=1, status=f"{parts.n_v:,} verts  {ev.count / 1e6:.1f}M samples")
    finally:
        if prog is not None:
            prog.stop()
    t_blocks = time.perf_counter() - t0 - t_coarse
    if not parts.faces:
        _no_surface(lo, hi, res, band.fmin, band.fmax)

    vertices, faces = _merge_seams(parts, grid)
    n_before_roi = len(faces)
    if cfg.roi == "sphere":
        from .components import inside_unit_sphere

        vertices, faces = inside_unit_sphere(vertices, faces)
    n_before_largest = len(faces)
    if cfg.keep_largest:
        from .components import largest_component

        vertices, faces = largest_component(vertices, faces)
    faces = faces.astype(np.int32)
    t_merge = time.perf_counter() - t0 - t_coarse - t_blocks
    stats = {
        "res": res,
        "block": block,
        "mode": "dense" if band.dense else "narrow-band",
        "coarse_cell": band.S,
        "margin": cfg.margin,
        "blocks_total": nb**3,
        "blocks_active": len(band.blocks),
        "blocks_with_surface": parts.n_crossing_blocks,
        "sdf_samples": int(ev.count),
        "dense_samples": int(R) ** 3,
        "vertices": int(len(vertices)),
        "faces": int(len(faces)),
        "faces_before_keep_largest": int(n_before_largest),
        "faces_outside_roi": int(n_before_roi - n_before_largest),
        "seconds": round(time.perf_counter() - t0, 3),
        "cpu_seconds": round(time.process_time() - cpu0, 3),  # all threads; wall time suffers under contention
        "seconds_coarse": round(t_coarse, 3),
        "seconds_blocks": round(t_blocks, 3),
        "seconds_merge": round(t_merge, 3),
        "seconds_attributes": 0.0,  # none here: extract_mesh_config adds them
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "device": str(ev.device),
    }
    return Geometry(vertices=vertices, faces=faces, stats=stats, device=ev.device)


@dataclass
class _Band:
    """The coarse pass: the blocks that can hold surface and the coarse cells near it."""

    blocks: list[tuple[int, int, int]]
    coarse_act: np.ndarray | None  # (nc, nc, nc) bool; None when dense
    S: int  # coarse cell size in fine cells (1: dense)
    dense: bool
    fmin: float
    fmax: float


def _coarse_band(ev, grid, cfg: MeshConfig, res: int, block: int, nb: int) -> _Band:
    S = 1 if cfg.dense else _coarse_size(res, block, cfg.coarse_cells)
    dense = cfg.dense or S == 1  # a grid too small for a coarse level: the band would cost more than dense
    if dense:
        return _Band([tuple(b) for b in np.ndindex(nb, nb, nb)], None, S, True, math.inf, -math.inf)
    nc = -(-res // S)
    check_memory(nc**3 * COARSE_BYTES, f"--res {res}: the coarse pass ({nc}^3 cells)")
    ci = np.stack(np.meshgrid(*[np.arange(nc)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    fc = ev(grid.points((ci + 0.5) * S)).reshape(nc, nc, nc)
    coarse_act = np.abs(fc) <= cfg.margin * grid.half_diag(S)
    per = block // S  # coarse cells per block edge
    pad = nb * per - nc
    padded = np.pad(coarse_act, ((0, pad),) * 3)
    blk_any = padded.reshape(nb, per, nb, per, nb, per).any(axis=(1, 3, 5))
    near = int((np.abs(fc) <= grid.half_diag(S)).sum())  # coarse cells the surface passes through, about
    check_memory(near * S * S * MESH_BYTES, f"--res {res}: a mesh of about {near * S * S / 1e6:.0f}M vertices")
    return _Band([tuple(b) for b in np.argwhere(blk_any)], coarse_act, S, False, float(fc.min()), float(fc.max()))


@dataclass
class _BlockParts:
    """Per-block marching-cubes output, before the seams are merged."""

    verts: list[np.ndarray] = dc_field(default_factory=list)
    keys: list[np.ndarray] = dc_field(default_factory=list)
    faces: list[np.ndarray] = dc_field(default_factory=list)
    n_v: int = 0
    n_crossing_blocks: int = 0


def _fine_cells(b, ev, grid, cfg: MeshConfig, band: _Band, origin: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The block's fine cells the surface can cross: the coarse cells split down to 2x2x2 bricks."""
    S = band.S
    per = cfg.block // S  # coarse cells per block edge
    sub = band.coarse_act[b[0] * per : (b[0] + 1) * per, b[1] * per : (b[1] + 1) * per, b[2] * per : (b[2] + 1) * per]
    cells = np.argwhere(sub).astype(np.int64)  # local, in units of s cells
    s = S
    while s > 2 and len(cells):
        cells = (cells[:, None, :] * 2 + OFF8[None]).reshape(-1, 3)
        s //= 2
        cells = cells[(cells * s < n).all(axis=1)]
        f = ev(grid.points(origin + (cells + 0.5) * s))
        cells = cells[np.abs(f) <= cfg.margin * grid.half_diag(s)]
    if s == 2 and len(cells):
        cells = (cells[:, None, :] * 2 + OFF8[None]).reshape(-1, 3)
    return cells[(cells < n).all(axis=1)]


def _mesh_block(b, ev, grid, cfg: MeshConfig, band: _Band, parts: _BlockParts, res: int, block: int, R: int,
                marching_cubes) -> None:
    """Marching cubes on one block's needed samples; appends to `parts` (nothing when it has no crossing)."""
    origin = np.asarray(b, dtype=np.int64) * block
    n = np.minimum(block, res - origin)  # cells of this block per axis
    fine = None if band.dense else _fine_cells(b, ev, grid, cfg, band, origin, n)
    if fine is not None and not len(fine):
        return
    vol_shape = tuple(int(x) + 1 for x in n)
    if fine is None:  # dense: every cell
        need = np.ones(vol_shape, dtype=bool)
        mask = None
    else:
        occ = np.zeros(tuple(int(x) for x in n), dtype=bool)
        occ[fine[:, 0], fine[:, 1], fine[:, 2]] = True
        need = np.zeros(vol_shape, dtype=bool)
        for o in OFF8:
            need[o[0] : o[0] + n[0], o[1] : o[1] + n[1], o[2] : o[2] + n[2]] |= occ
        mask = np.zeros(vol_shape, dtype=bool)
        mask[1:, 1:, 1:] = occ  # scikit-image masks a cell by its upper corner
    pidx = np.argwhere(need)
    vals = ev(grid.points(origin + pidx))
    band.fmin, band.fmax = min(band.fmin, float(vals.min())), max(band.fmax, float(vals.max()))
    if not (vals.min() <= 0.0 < vals.max()):  # scikit-image counts f == 0 as inside
        return
    vol = np.ones(vol_shape, dtype=np.float32)
    vol[need] = _nudge_zeros(vals, NUDGE * float(grid.h.min()))
    del need, vals, pidx
    try:
        v, fcs, _, _ = marching_cubes(vol, 0.0, mask=mask, allow_degenerate=True)
    except (RuntimeError, ValueError):  # no cell of the mask crosses zero
        return
    del vol, mask
    if len(fcs):
        parts.n_crossing_blocks += 1
        v = v.astype(np.float64)
        parts.keys.append(_edge_keys(v, origin, R))  # also snaps v onto grid points
        parts.verts.append(v + origin[None, :])
        parts.faces.append(fcs.astype(np.int64) + parts.n_v)
        parts.n_v += len(v)


def _nudge_zeros(vals: np.ndarray, eps: float) -> np.ndarray:
    """SDF samples within eps of 0 set to -eps (f <= 0, inside, as scikit-image counts them) or +eps.

    Why: a sample a hair off zero puts the vertices of every edge crossing at it within float32 resolution of
    the grid point; they then lose the edge they lie on (_edge_keys snaps them onto the point) and merge into
    one vertex, which can join two sheets along an edge (non-manifold edges, duplicate faces: seen on a trained
    room at 512^3). Kept eps away, every vertex sits at least ~eps / |f1 - f0| of its edge from either end, and
    no vertex moves by more than about NUDGE of a voxel. Seam samples get the same value in both blocks."""
    small = np.abs(vals) < eps
    if small.any():
        vals = vals.copy()
        vals[small] = np.where(vals[small] > 0, eps, -eps)
    return vals


def _merge_seams(parts: _BlockParts, grid) -> tuple[np.ndarray, np.ndarray]:
    """One vertex per grid edge: seam vertices of neighbouring blocks share their key; degenerate faces go."""
    keys = np.concatenate(parts.keys)
    allv = np.concatenate(parts.verts)
    faces = np.concatenate(parts.faces)
    parts.keys, parts.verts, parts.faces = [], [], []
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    del keys
    verts_idx = allv[first]
    del allv
    faces = inverse.reshape(-1)[faces]
    good = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])
    return grid.points(verts_idx), faces[good]


def _no_surface(lo: np.ndarray, hi: np.ndarray, res: int, fmin: float, fmax: float) -> None:
    lo_s = ",".join(f"{x:g}" for x in lo)
    hi_s = ",".join(f"{x:g}" for x in hi)
    if fmin > 0:
        why = f"the SDF is positive everywhere sampled (min {fmin:.4g})"
    elif fmax < 0:
        why = f"the SDF is negative everywhere sampled (max {fmax:.4g})"
    else:
        why = f"no zero crossing was found on the {res}^3 grid"
    raise NoSurfaceError(f"no surface inside the bounds ({lo_s}) .. ({hi_s}): {why}")


COARSE_BYTES = 80  # per coarse cell: index triple (int64), centre (float64, and its temporary), SDF value
MESH_BYTES = 200  # per output vertex at the merge: vertex, edge key, about two faces, unique()'s copies


def check_memory(need: float, what: str) -> None:
    """Refuse, with the estimate, before an allocation this machine cannot hold (not after minutes of work)."""
    memory.check_memory(need, what, "lower --res or mesh a smaller --bounds")


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (Linux reports KiB, macOS bytes)."""
    import resource
    import sys

    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 2**20 if sys.platform == "darwin" else r / 1024


SDFCallable = Callable[[torch.Tensor], torch.Tensor]


class CallableField:
    """Wrap a bare `f(x) -> sdf` callable as an SDFField (for API users and tests)."""

    def __init__(self, fn: SDFCallable, device: str | torch.device = "cpu"):
        self.fn = fn
        self.device = torch.device(device)

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        return self.fn(x)
