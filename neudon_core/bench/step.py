"""`neudon bench step`: seconds per iteration and peak memory of one training step, preset vs preset.

Each (profile, preset) runs in its own subprocess so peak memory is its own; the uncertainty overhead is
reported as a ratio measured in the same run (timings on a shared machine are noisy, ratios less so).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass
class StepTiming:
    preset: str
    profile: str
    device: str
    rays: int
    s_it_stage1: float
    s_it_stage2: float
    s_it: float  # mean of both stages (one run is half each)
    peak_mem_mb: float


def time_steps(scene_dir: str, preset: str, profile: str, steps: int = 10, warmup: int = 2,
               overrides: list[str] | None = None, device: str | None = None) -> StepTiming:
    """Time `steps` iterations in each stage (after `warmup`), in this process."""
    import resource

    import torch

    from ..device import pick_device
    from ..scene.model import Scene
    from ..method.config import resolve_config
    from ..method.stages import switch_step
    from ..train.trainer import Trainer

    dev = pick_device(device)
    cfg = resolve_config(preset, profile, None, overrides or [])
    scene = Scene.load(scene_dir)
    tr = Trainer(scene, cfg, dev)
    out = []
    for start in (0, switch_step(cfg)):
        tr.step_i = start
        for _ in range(warmup):
            tr.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(steps):
            tr.step()
        if dev.type == "cuda":
            torch.cuda.synchronize()
        out.append((time.perf_counter() - t0) / steps)
    if dev.type == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2**20
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    return StepTiming(preset, profile, str(dev), cfg.train.rays, out[0], out[1], 0.5 * (out[0] + out[1]), peak)


def run_isolated(scene_dir: str, preset: str, profile: str, steps: int, overrides: list[str], device: str | None,
                 timeout: float = 1800) -> StepTiming:
    """time_steps in a fresh Python process (own peak memory), parsed from its JSON line."""
    args = json.dumps({"scene": scene_dir, "preset": preset, "profile": profile, "steps": steps,
                       "overrides": overrides, "device": device})
    code = ("import json,sys,dataclasses; from neudon_core.bench.step import time_steps; a=json.loads(sys.argv[1]); "
            "r=time_steps(a['scene'],a['preset'],a['profile'],a['steps'],overrides=a['overrides'],device=a['device']); "
            "print('RESULT '+json.dumps(dataclasses.asdict(r)))")
    proc = subprocess.run([sys.executable, "-c", code, args], capture_output=True, text=True, timeout=timeout)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return StepTiming(**json.loads(line[7:]))
    tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
    raise RuntimeError(f"bench step {preset}/{profile} failed: {tail[0]}")


def builtin_scene(workdir: Path) -> str:
    """The small object `bench step` and `bench parity` run on (12 views, 96x96), made once in `workdir`."""
    from ..synthetic.scenes import generate_scene

    scene_dir = str(Path(workdir) / "bench_scene")
    if not (Path(scene_dir) / "scene.json").is_file():
        generate_scene(scene_dir, kind="object", n_views=12, width=96, height=96, progress=False)
    return scene_dir


def bench_step(scene_dir: str | None, presets: list[str], profiles: list[str], steps: int, overrides: list[str],
               device: str | None, workdir: Path) -> dict[str, Any]:
    """All (profile, preset) timings plus the overhead ratio of each preset over the first one."""
    if scene_dir is None:
        scene_dir = builtin_scene(workdir)
    rows = []
    for profile in profiles:
        for preset in presets:
            rows.append(run_isolated(scene_dir, preset, profile, steps, overrides, device))
    ratios = {}
    for profile in profiles:
        base = next(r for r in rows if r.profile == profile and r.preset == presets[0])
        for r in rows:
            if r.profile == profile and r.preset != presets[0]:
                ratios[f"{profile}:{r.preset}/{presets[0]}"] = r.s_it / base.s_it
    import dataclasses

    return {"scene": scene_dir, "steps": steps, "rows": [dataclasses.asdict(r) for r in rows], "ratios": ratios}
