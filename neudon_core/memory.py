"""Memory estimates before big allocations: refuse with the estimate and what to lower, not fail after minutes."""

from __future__ import annotations

from .errors import ConfigError


def available_bytes() -> int | None:
    """MemAvailable of /proc/meminfo (Linux); None where unknown (then nothing is refused)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def check_memory(need: float, what: str, advice: str) -> None:
    have = available_bytes()
    if have is not None and need > have:
        raise ConfigError(f"{what} needs about {need / 2**30:.1f} GiB, {have / 2**30:.1f} GiB are available; {advice}")
