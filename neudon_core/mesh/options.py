"""Parsing of user-typed mesh options, so a bad value is one clear line instead of a usage dump."""

from __future__ import annotations

import math

from ..errors import ConfigError


def parse_positive_int(text: str | int, what: str) -> int:
    s = str(text).strip()
    try:
        v = int(s)
    except ValueError:
        raise ConfigError(f"{what} must be a positive integer, got {s!r}") from None
    if v < 1:
        raise ConfigError(f"{what} must be a positive integer, got {v}")
    return v


def parse_bounds(text: str | None) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """'xmin,ymin,zmin,xmax,ymax,zmax' in normalised units; default the [-1, 1]^3 box."""
    if text is None or str(text).strip() == "":
        return ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    parts = [p for p in str(text).replace(" ", "").split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(f"--bounds must be 6 numbers xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}") from None
    if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"--bounds must be 6 finite numbers xmin,ymin,zmin,xmax,ymax,zmax, got {text!r}")
    lo, hi = tuple(vals[:3]), tuple(vals[3:])
    if not all(a < b for a, b in zip(lo, hi)):
        raise ConfigError(f"--bounds must have min < max on every axis, got {text!r}")
    return lo, hi  # type: ignore[return-value]
