"""PNG plots of evaluation results (matplotlib, Agg backend: no display needed) and error colours."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..atomic import write_with

if TYPE_CHECKING:  # pragma: no cover
    from .metrics import GeometryMetrics
    from .sparsification import SparsificationResult

ERROR_CMAP = "hot_r"  # the T&T toolbox's colouring: white = on the surface, dark = far


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def error_colors(dist: np.ndarray, cap: float, cmap: str = ERROR_CMAP) -> np.ndarray:
    """(N,) distances -> (N,3) RGB in [0,1], distance capped at `cap` (3 x threshold, like T&T)."""
    plt = _plt()
    x = np.clip(np.asarray(dist, dtype=float) / max(cap, 1e-12), 0.0, 1.0)
    return np.asarray(plt.get_cmap(cmap)(x))[:, :3]


def plot_prf(m: "GeometryMetrics", path: str | Path, title: str = "") -> Path:
    """Precision, recall and F1 against the distance threshold, with the evaluated thresholds marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    c = m.curves
    ax.plot(c.thresholds, c.precision, label="precision", color="tab:blue")
    ax.plot(c.thresholds, c.recall, label="recall", color="tab:orange")
    ax.plot(c.thresholds, c.f1, label="F1", color="black", lw=2)
    for a in m.at:
        ax.axvline(a.threshold, color="gray", ls="--", lw=0.8)
        ax.annotate(f"F1 {a.f1:.3f}", (a.threshold, a.f1), textcoords="offset points", xytext=(4, -12), fontsize=8)
    ax.set_xlim(0, float(c.thresholds[-1]))
    ax.set_ylim(0, 1.02)
    return _finish(plt, fig, ax, path, "distance threshold", "share of points", "lower right",
                   title or f"acc {m.acc:.4g}  comp {m.comp:.4g}  chamfer {m.chamfer:.4g}")


def _finish(plt, fig, ax, path: str | Path, xlabel: str, ylabel: str, legend_loc: str, title: str) -> Path:
    """Labels, grid, legend, title; then an atomic PNG write and the figure closed."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_loc)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    out = write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)
    return out


def plot_sparsification(r: "SparsificationResult", path: str | Path, title: str = "") -> Path:
    """Oracle / random / uncertainty sparsification curves (normalised MAE of the kept vertices)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    ax.plot(r.fractions, r.oracle, label="oracle (by error)", color="tab:green")
    ax.plot(r.fractions, r.random, label="random", color="gray", ls="--")
    ax.plot(r.fractions, r.uncertainty, label="by SDF variance", color="tab:red", lw=2)
    ax.fill_between(r.fractions, r.oracle, r.uncertainty, color="tab:red", alpha=0.12)
    ax.set_xlim(0, 1)
    ax.set_ylim(bottom=0)
    return _finish(plt, fig, ax, path, "fraction of vertices removed (most uncertain first)",
                   "MAE of kept vertices / MAE of all", "upper right",
                   title or f"AUSE {r.ause:.3f} (random {r.ause_random:.3f})   MAE {r.mae:.4g}")
