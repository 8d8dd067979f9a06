"""`neudon bench encoding`: forward, backward and optimiser step of the hash grid, fast path vs dense reference.

Why subprocesses: peak memory of torch work is only honest per process (`ru_maxrss` on CPU,
`torch.cuda.max_memory_allocated` on CUDA), so every (size, points, impl) case runs in a fresh child; the
cases alternate fast / reference so machine load hits both alike, and the ratio compares cases of the
same run. Points are ray samples (rays through the unit sphere, evenly spaced along each ray), the
spatially coherent pattern the renderer feeds the grid.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field

import torch

from neudon_core.errors import ConfigError, NeudonError

SAMPLES_PER_RAY = 48
SIZES = ("paper", "cpu")


@dataclass
class EncodingBenchConfig:
    sizes: tuple[str, ...] = SIZES
    points: int = 512 * SAMPLES_PER_RAY  # 512 rays x 48 samples
    scales: tuple[int, ...] = (1, 4)  # measure points * each scale
    repeats: int = 5
    warmup: int = 2
    device: str = "auto"
    threads: int = 0  # torch intra-op threads in the workers; 0 = torch's default

    def validate(self) -> None:
        bad = [s for s in self.sizes if s not in SIZES]
        if bad or not self.sizes:
            raise ConfigError(f"bench encoding: unknown size(s) {bad or self.sizes}; choose from {', '.join(SIZES)}")
        if self.points < SAMPLES_PER_RAY or self.repeats < 1 or self.warmup < 0 or any(s < 1 for s in self.scales):
            raise ConfigError(
                f"bench encoding: need points >= {SAMPLES_PER_RAY}, repeats >= 1, warmup >= 0, scales >= 1"
            )


@dataclass
class CaseResult:
    size: str
    impl: str
    points: int
    device: str
    forward_s: float
    backward_s: float
    step_s: float
    total_s: float
    peak_mb: float  # CPU: max RSS growth of the worker over its start (after imports); CUDA: max allocated
    raw: dict = field(default_factory=dict)


def grid_config(size: str):
    from neudon_core.fields.encoding import HashGridConfig

    if size == "paper":
        return HashGridConfig.paper()
    from neudon_core.method.config import resolve_config

    return resolve_config("neudonatello", "cpu").grid  # the cpu profile's geometry grid (neudon_core.presets)


def ray_points(n_points: int, device: torch.device, seed: int = 0) -> torch.Tensor:
    """n_points // 48 rays from a sphere of radius 1.5 towards the object, 48 evenly spaced samples each."""
    g = torch.Generator().manual_seed(seed)
    n_rays = max(1, n_points // SAMPLES_PER_RAY)
    o = torch.randn(n_rays, 3, generator=g)
    o = 1.5 * o / o.norm(dim=1, keepdim=True)
    d = -o + 0.4 * torch.randn(n_rays, 3, generator=g)
    d = d / d.norm(dim=1, keepdim=True)
    t = torch.linspace(0.1, 2.9, SAMPLES_PER_RAY)
    t = t[None] + torch.rand(n_rays, SAMPLES_PER_RAY, generator=g) * (2.8 / SAMPLES_PER_RAY)  # stratified
    x = (o[:, None] + t[..., None] * d[:, None]).reshape(-1, 3)
    return x.clamp(-1, 1).to(device)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def run_case(size: str, impl: str, n_points: int, repeats: int, warmup: int, device_name: str) -> CaseResult:
    """Time one case in this process: median over `repeats` of each phase, after `warmup` untimed steps."""
    from neudon_core.device import pick_device
    from neudon_core.fields.encoding import HashGrid
    from neudon_core.optim import LazyAdamW

    from neudon_core.fields import hashgrid_cpu

    device = pick_device(device_name)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    torch.manual_seed(0)
    grid = HashGrid(grid_config(size), "reference" if impl == "reference" else "fast").to(device)
    if impl == "floor":
        return _floor_case(size, grid, n_points, repeats, warmup, device, rss0)
    if impl == "fast-torch":  # the sparse path in plain torch ops: no fused CPU kernels (this worker only)
        grid.use_kernels = False
        hashgrid_cpu.AVAILABLE = False
    kernels = impl == "fast" and device.type == "cpu" and hashgrid_cpu.AVAILABLE
    if impl != "reference":
        opt = LazyAdamW([grid.table], lr=1e-3, betas=(0.9, 0.99), eps=1e-15, weight_decay=0.01)
    else:
        opt = torch.optim.AdamW([grid.table], lr=1e-3, betas=(0.9, 0.99), eps=1e-15, weight_decay=0.01)
    head = torch.randn(grid.out_dim, device=device)  # a fixed linear read-out stands in for the MLP
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times: dict[str, list[float]] = {"forward": [], "backward": [], "step": []}
    for it in range(warmup + repeats):
        x = ray_points(n_points, device, seed=it)
        _sync(device)
        t0 = time.perf_counter()
        loss = (grid(x) @ head).square().mean()
        _sync(device)
        t1 = time.perf_counter()
        loss.backward()
        _sync(device)
        t2 = time.perf_counter()
        opt.step()
        opt.zero_grad(set_to_none=True)
        _sync(device)
        t3 = time.perf_counter()
        if it >= warmup:
            times["forward"].append(t1 - t0)
            times["backward"].append(t2 - t1)
            times["step"].append(t3 - t2)
    if device.type == "cuda":
        peak_mb = torch.cuda.max_memory_allocated(device) / 2**20
    else:  # ru_maxrss is KiB on Linux
        peak_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    med = {k: statistics.median(v) for k, v in times.items()}
    return CaseResult(
        size=size,
        impl=impl,
        points=n_points,
        device=str(device),
        forward_s=med["forward"],
        backward_s=med["backward"],
        step_s=med["step"],
        total_s=sum(med.values()),
        peak_mb=peak_mb,
        raw=dict(times=times, table_rows=grid.table.shape[0], params=grid.table.numel(), cpu_kernels=kernels),
    )


def _floor_case(size: str, grid, n_points: int, repeats: int, warmup: int, device, rss0: int) -> CaseResult:
    """The bare memory traffic of one batch (see `encoding_floor`): no implementation can go below it."""
    from neudon_core.bench import encoding_floor

    def timer(fn) -> float:
        t = time.perf_counter()
        fn()
        return time.perf_counter() - t

    times = encoding_floor.floor_phases(grid, ray_points(n_points, device, seed=0), repeats, warmup, timer)
    med = {k: statistics.median(v) for k, v in times.items()}
    return CaseResult(size=size, impl="floor", points=n_points, device=str(device), forward_s=med["forward"],
                      backward_s=med["backward"], step_s=med["step"], total_s=sum(med.values()),
                      peak_mb=(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024,
                      raw=dict(times=times, table_rows=grid.table.shape[0], params=grid.table.numel(), cpu_kernels=True))


def _run_worker(case: dict, threads: int) -> CaseResult:
    cmd = [sys.executable, "-m", "neudon_core.bench.encoding", json.dumps(dict(case, threads=threads))]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise NeudonError(f"bench encoding: worker for {case['size']}/{case['impl']}/{case['points']} failed: {tail}")
    return CaseResult(**json.loads(proc.stdout.strip().splitlines()[-1]))


def impls(cfg: EncodingBenchConfig) -> tuple[str, ...]:
    """fast (fused CPU kernels where they apply), the reference, and on CPU the plain-torch sparse path and the
    memory-traffic floor too."""
    from neudon_core.device import pick_device
    from neudon_core.fields import hashgrid_cpu

    on_cpu = pick_device(cfg.device).type == "cpu"
    return ("fast", "fast-torch", "reference", "floor") if on_cpu and hashgrid_cpu.AVAILABLE else ("fast", "reference")


def cases(cfg: EncodingBenchConfig) -> list[dict]:
    out = []
    for size in cfg.sizes:
        for scale in cfg.scales:
            for impl in impls(cfg):
                out.append(
                    dict(size=size, impl=impl, points=cfg.points * scale, repeats=cfg.repeats, warmup=cfg.warmup,
                         device=cfg.device)
                )
    return out


def run_bench(cfg: EncodingBenchConfig, on_case=None) -> dict:
    """Run every case in its own worker; returns {"cases": [...], "ratios": [...]} ready for JSON."""
    cfg.validate()
    results: list[CaseResult] = []
    for case in cases(cfg):
        r = _run_worker(case, cfg.threads)
        results.append(r)
        if on_case:
            on_case(r)
    ratios = []
    for size in cfg.sizes:
        for scale in cfg.scales:
            n = cfg.points * scale
            f = next(r for r in results if (r.size, r.points, r.impl) == (size, n, "fast"))
            ref = next(r for r in results if (r.size, r.points, r.impl) == (size, n, "reference"))
            ft = next((r for r in results if (r.size, r.points, r.impl) == (size, n, "fast-torch")), None)
            fl = next((r for r in results if (r.size, r.points, r.impl) == (size, n, "floor")), None)
            ratios.append(
                dict(
                    speedup_total_fast_torch=None if ft is None else ref.total_s / ft.total_s,
                    speedup_total_floor=None if fl is None else ref.total_s / fl.total_s,
                    size=size,
                    points=n,
                    speedup_total=ref.total_s / f.total_s,
                    speedup_forward=ref.forward_s / f.forward_s,
                    speedup_backward=ref.backward_s / f.backward_s,
                    speedup_step=ref.step_s / f.step_s,
                    peak_mb_fast=f.peak_mb,
                    peak_mb_reference=ref.peak_mb,
                )
            )
    return dict(config=asdict(cfg), cases=[asdict(r) for r in results], ratios=ratios, torch=torch.__version__)


def _worker_main(arg: str) -> None:
    case = json.loads(arg)
    threads = int(case.pop("threads", 0))
    if threads:
        torch.set_num_threads(threads)
    r = run_case(case["size"], case["impl"], case["points"], case["repeats"], case["warmup"], case["device"])
    print(json.dumps(asdict(r)))


if __name__ == "__main__":
    _worker_main(sys.argv[1])
