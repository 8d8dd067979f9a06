"""`neudon bench mesh`: narrow-band marching cubes at high resolution, time and peak memory.

Measured in fresh subprocesses so peak RSS (ru_maxrss) belongs to the extraction alone:
  1. narrow-band at `res` (default 2048): seconds, peak RSS, vertices, faces;
  2. at `compare_res` (default 512): narrow-band and dense blockwise evaluation of the same model in the
     same process, their time ratio, and how far apart the two meshes are (a conservative band gives the
     same mesh).

Fields: a trained run (`--run`), exact analytic SDFs, or `neural`: a stand-in hash-grid + MLP SDF
(plain torch) fitted for a minute or two to `spot.ply`, so per-point cost and non-Lipschitz behaviour
are realistic before trained runs exist.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError, InputError
from ..progress import console, make_progress

FIELDS = ("neural", "sphere", "torus", "box", "run")


# ---------------------------------------------------------------------------------------------------
# the stand-in neural SDF


class HashGridSDF(nn.Module):
    """neudon's hash grid (dense-gradient path) + small MLP; f = |x| - r0 + mlp: a realistic per-point cost."""

    def __init__(self, levels: int = 8, log2_table: int = 15, features: int = 2, base: int = 16, finest: int = 512, width: int = 64):
        super().__init__()
        from ..fields.encoding import HashGrid, HashGridConfig

        self.grid = HashGrid(HashGridConfig(n_levels=levels, n_features=features, log2_table=log2_table, base_res=base,
                                            finest_res=finest), impl="reference")
        self.mlp = nn.Sequential(nn.Linear(levels * features + 3, width), nn.Softplus(beta=100), nn.Linear(width, width), nn.Softplus(beta=100))
        self.out = nn.Linear(width, 1)
        self.var_head = nn.Linear(width, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.r0 = 0.5

    @property
    def device(self) -> torch.device:
        return self.grid.table.device

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.grid(x)

    def hidden(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([self.encode(x), x], dim=-1))

    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        return x.norm(dim=-1) - self.r0 + self.out(self.hidden(x)).squeeze(-1)

    def sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.enable_grad():
            x = x.detach().requires_grad_(True)
            f = self.sdf(x)
            (g,) = torch.autograd.grad(f.sum(), x)
        return f.detach(), g.detach()

    def color(self, x: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        return 0.5 + 0.5 * normal

    def variance(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.softplus(self.var_head(self.hidden(x))).squeeze(-1) + 1e-6


def spot_sdf_samples(mesh_path: Path, n: int = 1_000_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points and exact signed distances for the mesh scaled into the unit sphere (radius 0.8)."""
    import open3d as o3d
    import trimesh

    try:
        m = trimesh.load(mesh_path, force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad input file
        raise InputError(f"{mesh_path}: cannot read mesh ({e})") from None
    v = np.asarray(m.vertices, dtype=np.float64)
    c = 0.5 * (v.min(0) + v.max(0))
    v = (v - c) * (0.8 / np.linalg.norm(v - c, axis=1).max())
    rng = np.random.default_rng(seed)
    surf = trimesh.Trimesh(v, m.faces, process=False).sample(n // 2, seed=seed)
    pts = np.concatenate(
        [
            surf[: n // 4] + rng.normal(0, 0.005, (n // 4, 3)),
            surf[n // 4 :] + rng.normal(0, 0.03, (len(surf) - n // 4, 3)),
            rng.uniform(-1, 1, (n - len(surf), 3)),
        ]
    ).astype(np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(np.asarray(m.faces, dtype=np.uint32)))
    d = scene.compute_signed_distance(o3d.core.Tensor(pts)).numpy()
    return pts, d.astype(np.float32)


def fit_standin(mesh_path: Path, seconds: float = 90.0, batch: int = 2**12, progress: bool = True) -> tuple[HashGridSDF, dict[str, float]]:
    """Fit the stand-in to the mesh SDF with an L1 loss for a fixed wall-clock budget."""
    torch.manual_seed(0)
    pts, d = spot_sdf_samples(mesh_path)
    X, Y = torch.from_numpy(pts), torch.from_numpy(d)
    net = HashGridSDF()
    opt = torch.optim.Adam([{"params": [net.grid.table], "lr": 1e-2}, {"params": list(net.mlp.parameters()) + list(net.out.parameters()), "lr": 2e-3}])
    t0, step, loss_v = time.perf_counter(), 0, float("nan")
    prog = make_progress() if progress else None
    task = prog.add_task("fit stand-in SDF", total=int(seconds), status="") if prog else None
    if prog:
        prog.start()
    try:
        while time.perf_counter() - t0 < seconds:
            i = torch.randint(0, len(X), (batch,))
            loss = (net.sdf(X[i]) - Y[i]).abs().mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            loss_v = float(loss.detach())
            if prog:
                prog.update(task, completed=min(int(time.perf_counter() - t0), int(seconds)), status=f"step {step}  L1 {loss_v:.4f}")
    finally:
        if prog:
            prog.stop()
    with torch.no_grad():
        i = torch.randint(0, len(X), (2**16,))
        l1 = float((net.sdf(X[i]) - Y[i]).abs().mean())
    return net.eval(), {"fit_steps": step, "fit_seconds": round(time.perf_counter() - t0, 1), "fit_l1": l1}


# ---------------------------------------------------------------------------------------------------
# fields by name (used in the worker subprocess)


def load_field(spec: dict[str, Any], device: torch.device):
    kind = spec["field"]
    if kind in ("sphere", "torus", "box"):
        from ..mesh.analytic import ANALYTIC

        return ANALYTIC[kind](device=device), None
    if kind == "neural":
        net = HashGridSDF()
        net.load_state_dict(torch.load(spec["weights"], map_location=device, weights_only=True))
        return net.to(device).eval(), None
    if kind == "run":
        from ..mesh.runs import load_run_field

        return load_run_field(spec["run"], device)
    raise ConfigError(f"unknown bench field {kind!r} (expected one of {', '.join(FIELDS)})")


def _worker(spec_path: str) -> None:
    """Run the extractions named in the spec file and write their stats as JSON (one fresh process)."""
    from ..device import pick_device
    from ..mesh import extract_mesh
    from ..mesh.narrowband import peak_rss_mb

    spec = json.loads(Path(spec_path).read_text())
    dev = pick_device(spec.get("device"))
    field, _ = load_field(spec, dev)
    out: dict[str, Any] = {"rss_after_load_mb": round(peak_rss_mb(), 1)}
    meshes = {}
    for job in spec["jobs"]:
        t0 = time.perf_counter()
        r = extract_mesh(field, res=job["res"], block=spec["block"], dense=job.get("dense", False), margin=spec["margin"], colors=job.get("colors", True), uncertainty=job.get("colors", True), progress=spec.get("progress", True))
        r.stats["wall_seconds"] = round(time.perf_counter() - t0, 3)
        out[job["name"]] = r.stats
        meshes[job["name"]] = r
    if "narrow" in meshes and "dense" in meshes:
        out["agreement"] = mesh_agreement(meshes["narrow"], meshes["dense"], h=2.0 / spec["jobs"][0]["res"])
    Path(spec["out"]).write_text(json.dumps(out))


def mesh_agreement(a, b, h: float) -> dict[str, float]:
    """Symmetric Chamfer and max distance between two meshes' vertices, in voxels; face counts."""
    from scipy.spatial import cKDTree

    d_ab = cKDTree(b.vertices).query(a.vertices, workers=1)[0]
    d_ba = cKDTree(a.vertices).query(b.vertices, workers=1)[0]
    return {
        "chamfer_voxels": float(0.5 * (d_ab.mean() + d_ba.mean()) / h),
        "max_voxels": float(max(d_ab.max(), d_ba.max()) / h),
        "faces_narrow": int(len(a.faces)),
        "faces_dense": int(len(b.faces)),
    }


def _run_worker(spec: dict[str, Any], tmp: Path, name: str, timeout: float | None = None) -> dict[str, Any]:
    spec = dict(spec, out=str(tmp / f"{name}.json"))
    sp = tmp / f"{name}.spec.json"
    sp.write_text(json.dumps(spec))
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "neudon_core.bench.mesh", str(sp)], timeout=timeout)
    if proc.returncode != 0:
        raise InputError(f"bench worker '{name}' failed with exit code {proc.returncode} (see the messages above)")
    res = json.loads(Path(spec["out"]).read_text())
    res["process_seconds"] = round(time.perf_counter() - t0, 2)
    return res


@dataclass
class MeshBenchConfig:
    field: str = "neural"
    run: str | None = None
    res: int = 2048
    compare_res: int = 512
    block: int = 128
    margin: float = 2.0
    fit_seconds: float = 90.0
    device: str | None = None
    mesh: str | None = None  # mesh the stand-in is fitted to (default: shared data spot.ply)


def default_spot() -> Path:
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "meshes" / "spot.ply"


def run_mesh_bench(cfg: MeshBenchConfig, progress: bool = True) -> dict[str, Any]:
    if cfg.field not in FIELDS:
        raise ConfigError(f"unknown bench field {cfg.field!r} (expected one of {', '.join(FIELDS)})")
    if cfg.res < 1 or cfg.compare_res < 1:
        raise ConfigError("bench resolutions must be positive integers")
    report: dict[str, Any] = {"config": asdict(cfg), "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory(prefix="neudon-bench-mesh-") as td:
        tmp = Path(td)
        spec: dict[str, Any] = {"field": cfg.field, "block": cfg.block, "margin": cfg.margin, "device": cfg.device, "progress": progress}
        if cfg.field == "run":
            if not cfg.run:
                raise ConfigError("--field run needs --run RUN")
            from ..runs import check_run

            check_run(cfg.run)
            spec["run"] = str(cfg.run)
        if cfg.field == "neural":
            mesh = Path(cfg.mesh) if cfg.mesh else default_spot()
            if not mesh.is_file():
                raise InputError(f"{mesh}: mesh for the neural stand-in not found (pass --mesh)")
            net, fit = fit_standin(mesh, seconds=cfg.fit_seconds, progress=progress)
            torch.save(net.state_dict(), tmp / "standin.pt")
            spec["weights"] = str(tmp / "standin.pt")
            report["fit"] = fit
        console.print(f"[bold]narrow band at {cfg.res}^3[/] (fresh process)")
        report["high"] = _run_worker(dict(spec, jobs=[{"name": "narrow", "res": cfg.res}]), tmp, "high")
        console.print(f"[bold]narrow band vs dense blockwise at {cfg.compare_res}^3[/] (one fresh process)")
        cmp_jobs = [{"name": "narrow", "res": cfg.compare_res, "colors": False}, {"name": "dense", "res": cfg.compare_res, "colors": False, "dense": True}]
        report["compare"] = _run_worker(dict(spec, jobs=cmp_jobs), tmp, "compare")
    c = report["compare"]
    report["speedup_vs_dense"] = round(c["dense"]["seconds"] / max(c["narrow"]["seconds"], 1e-9), 2)
    hi = report["high"]["narrow"]
    report["targets"] = {
        "high_res_under_10_min": hi["seconds"] < 600,
        "high_res_peak_rss_under_6_gib": hi["peak_rss_mb"] < 6 * 1024,
        "compare_speedup_at_least_10x": report["speedup_vs_dense"] >= 10,
    }
    return report


if __name__ == "__main__":
    _worker(sys.argv[1])
