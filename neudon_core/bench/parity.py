"""`neudon bench parity`: a training step, a render and a mesh on a device, against the CPU reference.

Why: on a CPU the hash grid and its optimiser run numba kernels; on CUDA (and on a CPU with the kernels off)
the same fields run the plain torch path. Both must compute the same numbers up to float32 rounding, and
nothing in the test suite can see a CUDA device. So this starts both sides from one set of weights, feeds
them the same random draws (rays, jitter, Monte Carlo noise), and reports by how much each loss term, each
parameter group's gradient, a held-out render and the extracted mesh differ.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch

# Tolerances of the verdict. float32 sums in another order differ by ~1e-6 relative; a sample that crosses
# a threshold (a proposal bin, the per-draw colour cut-off) moves a gradient by more, so gradients get 1e-2.
LOSS_RTOL = 1e-3
GRAD_RTOL = 1e-2
RENDER_MIN_DB = 40.0  # PSNR of the target's render against the reference's
MESH_MAX_CHAMFER_VOXELS = 0.05
# Shares of samples past a threshold move by one sample's worth where a value sits on it: absolute, not relative.
SHARE_KEYS = ("mc_share", "s_free")
SHARE_ATOL = 5e-3

_RANDOM = ("rand", "randn", "rand_like", "randn_like", "randint", "randperm")


@contextlib.contextmanager
def same_draws(seed: int) -> Iterator[None]:
    """Every torch.rand* call without its own generator draws from one seeded CPU generator and is then moved
    to the asked device, so two runs of the same code on two devices see the same numbers."""
    g = torch.Generator().manual_seed(seed)
    orig = {name: getattr(torch, name) for name in _RANDOM}

    def plain(name):
        def draw(*args, device=None, generator=None, **kw):
            if generator is not None:
                return orig[name](*args, device=device, generator=generator, **kw)
            kw.pop("pin_memory", None)
            t = orig[name](*args, generator=g, **kw)
            return t if device is None else t.to(device)
        return draw

    def like(name):
        base = "rand" if name == "rand_like" else "randn"

        def draw(t, *, dtype=None, device=None, **kw):
            out = orig[base](t.shape, generator=g, dtype=dtype or t.dtype)
            return out.to(device if device is not None else t.device)
        return draw

    try:
        for name in _RANDOM:
            setattr(torch, name, like(name) if name.endswith("_like") else plain(name))
        yield
    finally:
        for name, fn in orig.items():
            setattr(torch, name, fn)


@contextlib.contextmanager
def cpu_kernels(on: bool) -> Iterator[None]:
    """The numba hash-grid kernels on or off for the duration. Off also takes the sums CUDA takes (gathers and
    index_add_ instead of CSR products, fields/hashgrid_sparse.py), so a CPU target runs CUDA's ops."""
    from ..fields import hashgrid_cpu, hashgrid_sparse

    was, was_portable = hashgrid_cpu.AVAILABLE, hashgrid_sparse.PORTABLE
    hashgrid_cpu.AVAILABLE = bool(on) and was
    hashgrid_sparse.PORTABLE = None if on else True
    try:
        yield
    finally:
        hashgrid_cpu.AVAILABLE, hashgrid_sparse.PORTABLE = was, was_portable


@dataclass
class Side:
    device: torch.device
    kernels: bool  # the numba CPU kernels (a CPU reference); False: the torch path with CUDA's sums

    @property
    def label(self) -> str:
        if self.device.type == "cpu":
            return "cpu, numba kernels" if self.kernels else "cpu, torch path with CUDA's ops"
        return str(self.device)


@dataclass
class Check:
    what: str
    value: float
    limit: float
    ok: bool
    note: str = ""


@dataclass
class ParityResult:
    preset: str
    profile: str
    reference: str
    target: str
    checks: list[Check] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(a), 1e-12)


def _grads(tr) -> dict[str, list[torch.Tensor | None]]:
    out: dict[str, list[torch.Tensor | None]] = {}
    for g in tr.optimizer.param_groups:
        out[g["name"]] = [None if p.grad is None else
                          (p.grad.to_dense() if p.grad.is_sparse else p.grad).detach().float().cpu()
                          for p in g["params"]]
    return out


def _step(tr, side: Side, start: int, seed: int) -> tuple[dict[str, Any], dict[str, list]]:
    tr.step_i = start
    with cpu_kernels(side.kernels), same_draws(seed):
        rec = tr.step()
    return rec, _grads(tr)


def _compare_step(res: ParityResult, stage: int, ref_rec, ref_g, tgt_rec, tgt_g) -> None:
    skip = ("step", "stage", "s_bound", "var_cap")
    if ref_rec.get("skipped") or tgt_rec.get("skipped"):
        res.checks.append(Check(f"stage {stage}: step finite", 0.0, 0.0, False,
                                f"skipped (non-finite) on {'reference' if ref_rec.get('skipped') else 'target'}"))
        return
    for k, v in ref_rec.items():
        if k in skip or k.startswith("lr_") or not isinstance(v, float) or not math.isfinite(v):
            continue
        t = tgt_rec.get(k)
        if not isinstance(t, float) or not math.isfinite(t):
            res.checks.append(Check(f"stage {stage}: {k}", math.inf, LOSS_RTOL, False, "missing or not finite on the target"))
            continue
        if k in SHARE_KEYS:
            d = abs(v - t)
            res.checks.append(Check(f"stage {stage}: {k}", d, SHARE_ATOL, d <= SHARE_ATOL, f"{v:.6g} vs {t:.6g} (absolute)"))
            continue
        r = _rel(v, t)
        res.checks.append(Check(f"stage {stage}: {k}", r, LOSS_RTOL, r <= LOSS_RTOL, f"{v:.6g} vs {t:.6g}"))
    for name, ga in ref_g.items():
        gb = tgt_g.get(name, [])
        mismatch = [i for i, (a, b) in enumerate(zip(ga, gb)) if (a is None) != (b is None)]
        if mismatch or len(ga) != len(gb):
            res.checks.append(Check(f"stage {stage}: grad {name}", math.inf, GRAD_RTOL, False,
                                    f"gradient present on one side only (parameters {mismatch[:4]})"))
            continue
        pairs = [(a, b) for a, b in zip(ga, gb) if a is not None]
        if not pairs:
            continue
        # per tensor, not per group: a hash table's gradient is small beside the MLPs' early in a fit
        worst, where, total = 0.0, "", 0.0
        for a, b in pairs:
            na = float(a.norm())
            total += na * na
            if not bool(torch.isfinite(b).all()):
                worst, where = math.inf, f"non-finite in a {tuple(b.shape)} tensor"
                break
            r = float((a - b).norm()) / na if na > 0 else (0.0 if float(b.norm()) == 0 else math.inf)
            if r > worst:
                worst, where = r, f"worst: a {tuple(a.shape)} tensor"
        res.checks.append(Check(f"stage {stage}: grad {name}", worst, GRAD_RTOL, worst <= GRAD_RTOL,
                                f"|g| {math.sqrt(total):.3g}, {len(pairs)} tensors; {where or 'all equal'}"))


def _render(tr, side: Side, frame: int, width: int) -> dict[str, np.ndarray]:
    with cpu_kernels(side.kernels), same_draws(1), torch.no_grad():
        return tr.render_image(frame, width)


def _mesh(tr, side: Side, res: int):
    from ..checkpoint import TrainedSurface
    from ..mesh.narrowband import extract_mesh

    with cpu_kernels(side.kernels):
        m = extract_mesh(TrainedSurface(tr.fields, side.device), res=res, block=min(64, res), progress=False)
    tr.fields.train()
    return m


def check_parity(scene_dir: str | Path, preset: str, profile: str, target: torch.device,
                 overrides: list[str] | None = None, warm: int = 20, mesh_res: int = 128, seed: int = 0,
                 progress=None) -> ParityResult:
    """Reference: CPU with the numba kernels (the torch path where numba cannot build them). Target: `target`,
    with the torch path. `warm` reference steps first, so the compared fields are no longer the initial sphere."""
    from ..fields import hashgrid_cpu
    from ..method.config import resolve_config
    from ..method.stages import stage_at, switch_step
    from ..scene.model import Scene
    from ..train.trainer import Trainer

    cfg = resolve_config(preset, profile, None, list(overrides or []))
    scene = Scene.load(scene_dir)
    ref_side = Side(torch.device("cpu"), hashgrid_cpu.ready())
    tgt_side = Side(target, False)
    res = ParityResult(preset, profile, ref_side.label, tgt_side.label)
    ref = Trainer(scene, cfg, ref_side.device)
    tgt = Trainer(scene, cfg, tgt_side.device)
    ref.initialise_shape()
    with cpu_kernels(ref_side.kernels):
        for i in range(warm):
            ref.step_i = i
            ref.step()
            if progress is not None:
                progress()
    for start in (warm, max(warm + 1, switch_step(cfg))):
        if start >= cfg.train.iters:
            continue
        stage = stage_at(cfg, start)
        ref.apply_stage(stage)
        tgt.apply_stage(stage)
        tgt.fields.load_state_dict(ref.fields.state_dict())
        ref_rec, ref_g = _step(ref, ref_side, start, seed + start)
        tgt_rec, tgt_g = _step(tgt, tgt_side, start, seed + start)
        _compare_step(res, stage, ref_rec, ref_g, tgt_rec, tgt_g)
        if progress is not None:
            progress()
    tgt.fields.load_state_dict(ref.fields.state_dict())
    frame = (ref.held_out(1) or [0])[0]
    width = min(ref.scene.frames[frame].camera.width, 64)
    ra, rb = _render(ref, ref_side, frame, width), _render(tgt, tgt_side, frame, width)
    mse = float(np.mean((np.clip(ra["rgb"], 0, 1) - np.clip(rb["rgb"], 0, 1)) ** 2))
    db = -10 * math.log10(max(mse, 1e-20))
    res.checks.append(Check(f"render view {frame} ({width} px wide): PSNR target vs reference", db, RENDER_MIN_DB,
                            db >= RENDER_MIN_DB, "dB, higher is closer" + (" (identical)" if mse == 0 else "")))
    if progress is not None:
        progress()
    from .mesh import mesh_agreement

    ma, mb = _mesh(ref, ref_side, mesh_res), _mesh(tgt, tgt_side, mesh_res)
    if len(ma.faces) and len(mb.faces):
        agree = mesh_agreement(ma, mb, 2.0 / mesh_res)
        c = agree["chamfer_voxels"]
        res.checks.append(Check(f"mesh at {mesh_res}^3: Chamfer target vs reference", c, MESH_MAX_CHAMFER_VOXELS,
                                c <= MESH_MAX_CHAMFER_VOXELS, f"voxels; faces {len(ma.faces):,} vs {len(mb.faces):,}"))
        _compare_vertex_attributes(res, ma, mb)
    else:
        res.checks.append(Check(f"mesh at {mesh_res}^3", 0.0, 0.0, len(ma.faces) == len(mb.faces),
                                f"faces {len(ma.faces)} vs {len(mb.faces)} (no surface yet)"))
    if progress is not None:
        progress()
    return res


def _compare_vertex_attributes(res: ParityResult, ma, mb) -> None:
    """Vertex colours and SDF variance, where both meshes came out vertex for vertex the same (else they are not
    comparable one to one, and the Chamfer check speaks for the geometry)."""
    if len(ma.vertices) != len(mb.vertices) or not np.allclose(ma.vertices, mb.vertices, atol=1e-6):
        return
    if ma.colors is not None and mb.colors is not None:
        d = float(np.abs(ma.colors.astype(int) - mb.colors.astype(int)).max()) if len(ma.colors) else 0.0
        res.checks.append(Check("mesh: vertex colours, largest difference", d, 2.0, d <= 2.0, "of 255"))
    if ma.variance is not None and mb.variance is not None and len(ma.variance):
        a, b = ma.variance.astype(np.float64), mb.variance.astype(np.float64)
        r = float(np.linalg.norm(a - b) / max(np.linalg.norm(a), 1e-30))
        res.checks.append(Check("mesh: vertex SDF variance", r, LOSS_RTOL, r <= LOSS_RTOL, "relative"))


def result_dict(results: list[ParityResult]) -> dict[str, Any]:
    return {"ok": all(r.ok for r in results),
            "tolerances": {"loss_rtol": LOSS_RTOL, "share_atol": SHARE_ATOL, "grad_rtol": GRAD_RTOL,
                           "render_min_db": RENDER_MIN_DB,
                           "mesh_max_chamfer_voxels": MESH_MAX_CHAMFER_VOXELS},
            "runs": [{**{k: v for k, v in asdict(r).items() if k != "checks"}, "ok": r.ok,
                      "checks": [asdict(c) for c in r.checks]} for r in results]}
