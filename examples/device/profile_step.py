"""Where a training step's time goes on the device (torch.profiler), per stage: the device check's last part.

Usage: python3 examples/device/profile_step.py SCENE PRESET PROFILE [DEVICE]
Why: acceptance 2 of issue 16 is a ratio of step times; if `neudonatello` is over it on a GPU, this says which
kernels (per-draw colours, the uncertainty net, the grid) make the difference.
"""

from __future__ import annotations

import sys

import torch
from torch.profiler import ProfilerActivity, profile

from neudon_core.device import pick_device
from neudon_core.method.config import resolve_config
from neudon_core.method.stages import switch_step
from neudon_core.scene.model import Scene
from neudon_core.train.trainer import Trainer


def main(scene: str, preset: str, profile_name: str, device: str | None = None, steps: int = 5) -> None:
    dev = pick_device(device)
    cfg = resolve_config(preset, profile_name, None, [])
    tr = Trainer(Scene.load(scene), cfg, dev)
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if dev.type == "cuda" else [])
    for stage, start in ((1, 0), (2, switch_step(cfg))):
        tr.step_i = start
        for _ in range(3):  # warm-up: allocator, kernels' first launch, numba compilation
            tr.step()
        with profile(activities=acts) as prof:
            for _ in range(steps):
                tr.step()
            if dev.type == "cuda":
                torch.cuda.synchronize()
        print(f"== {preset} / {profile_name}, stage {stage}, {steps} steps on {dev}", flush=True)
        table = None
        for key in (("self_device_time_total", "self_cuda_time_total") if dev.type == "cuda" else ()) + ("self_cpu_time_total",):
            try:
                table = prof.key_averages().table(sort_by=key, row_limit=18, max_name_column_width=48)
                break
            except (AttributeError, KeyError, ValueError):
                continue
        print(table, flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:5])
