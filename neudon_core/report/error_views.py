"""Error-coloured pictures of a predicted mesh: each vertex coloured by its distance to the GT surface.

The colour scale is capped at 3 x threshold (the T&T toolbox convention); a colour bar in the PNG says
what a colour means, so the pictures can be read without the metrics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import write_with
from .snapshots import orbit_views, render_vertex_colors

ERROR_VIEW_CMAP = "turbo"  # blue = on the surface, red = at or beyond the cap; reads on a white background


def error_vertex_colors(dist: np.ndarray, cap: float, cmap: str = ERROR_VIEW_CMAP) -> np.ndarray:
    from ..evaluate.plots import error_colors

    return error_colors(dist, cap, cmap)


def save_error_views(vertices: np.ndarray, faces: np.ndarray, dist: np.ndarray, cap: float, out_prefix: str | Path,
                     n_views: int = 2, size: int = 512, title: str = "") -> list[Path]:
    """Write `<prefix>_view<k>.png` (mesh render + colour bar in units of `dist`); returns the paths."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    colors = error_vertex_colors(dist, cap)
    paths = []
    for k, c2w in enumerate(orbit_views(np.asarray(vertices), n_views)):
        img = render_vertex_colors(vertices, faces, colors, c2w, size, size)
        fig, ax = plt.subplots(figsize=(size / 100 + 1.2, size / 100), dpi=100)
        ax.imshow(np.clip(img, 0, 1))
        ax.axis("off")
        sm = ScalarMappable(norm=Normalize(0.0, cap), cmap=ERROR_VIEW_CMAP)
        cb = fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.02)
        cb.set_label("distance to GT (capped at 3 x threshold)", fontsize=7)
        cb.ax.tick_params(labelsize=7)
        if title:
            ax.set_title(f"{title} (view {k})", fontsize=8)
        fig.tight_layout()
        path = Path(f"{out_prefix}_view{k}.png")
        write_with(path, lambda p: fig.savefig(p, format="png"))
        plt.close(fig)
        paths.append(path)
    return paths
