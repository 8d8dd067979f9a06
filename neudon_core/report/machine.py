"""One line that says where a number was measured (benchmarks are meaningless without it)."""

from __future__ import annotations

import os
import platform
from typing import Any


def machine_info(device: str | None = None) -> dict[str, Any]:
    """CPU model, core count, memory, torch version and the compute device (GPU name when CUDA)."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem_gib = None
    try:
        mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
    info: dict[str, Any] = {
        "cpu": cpu,
        "cores": cores,
        "memory_gib": round(mem_gib, 1) if mem_gib else None,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "device": str(dev),
    }
    if str(dev).startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(dev))  # cuda:N names its own card
    return info


def machine_line(info: dict[str, Any]) -> str:
    mem = f", {info['memory_gib']:g} GiB" if info.get("memory_gib") else ""
    gpu = f", GPU {info['gpu']}" if info.get("gpu") else ""
    return (f"{info['cpu']}, {info['cores']} cores{mem}, torch {info['torch']} "
            f"({info['torch_threads']} threads), device {info['device']}{gpu}")
