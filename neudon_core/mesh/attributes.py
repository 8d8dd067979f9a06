"""Per-vertex colour (colour network, view direction -n, mean embedding) and SDF variance beta_f^2."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..progress import make_progress


def vertex_attributes(
    field: Any,
    vertices: np.ndarray,
    colors: bool = True,
    uncertainty: bool = True,
    batch: int = 2**16,
    progress: bool = True,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Colours as uint8 RGB and variance as float32, both (V, ...) in vertex order; None when not asked."""
    if not (colors or uncertainty) or len(vertices) == 0:
        return None, None
    from .narrowband import field_device

    dev = field_device(field)
    n = len(vertices)
    cols = np.empty((n, 3), dtype=np.uint8) if colors else None
    var = np.empty(n, dtype=np.float32) if uncertainty else None
    prog = make_progress() if progress else None
    task = None
    if prog is not None:
        prog.start()
        task = prog.add_task("vertex colours" if colors else "vertex variance", total=-(-n // batch), status="")
    try:
        for s in range(0, n, batch):
            x = torch.from_numpy(np.ascontiguousarray(vertices[s : s + batch], dtype=np.float32)).to(dev)
            if colors:
                with torch.enable_grad():
                    _, g = field.sdf_grad(x)
                g = g.detach()
                nrm = g / g.norm(dim=-1, keepdim=True).clamp_min(1e-12)
                with torch.no_grad():
                    c = field.color(x, nrm).float().clamp(0.0, 1.0)
                cols[s : s + len(x)] = (c * 255.0 + 0.5).to(torch.uint8).cpu().numpy()
            if uncertainty:
                with torch.no_grad():
                    var[s : s + len(x)] = field.variance(x).reshape(-1).float().cpu().numpy()
            if prog is not None:
                prog.advance(task)
    finally:
        if prog is not None:
            prog.stop()
    return cols, var
