"""Held-out-view preview PNGs: GT, RGB, depth, normals, SDF uncertainty and scale (pictures beat numbers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import runs
from ..atomic import write_with


def preview_panels(r: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    import matplotlib

    cm = matplotlib.colormaps
    acc = r.get("acc")
    fg = acc > 0.5 if acc is not None else np.ones(r["depth"].shape, bool)

    def cmap(name: str, v: np.ndarray, log: bool = False) -> np.ndarray:
        v = np.log10(np.maximum(v, 1e-12)) if log else v
        sel = v[fg] if fg.any() else v.reshape(-1)
        lo, hi = np.percentile(sel, 2), np.percentile(sel, 98)
        out = cm[name](np.clip((v - lo) / max(hi - lo, 1e-12), 0, 1))[..., :3]
        out[~fg] = 0.0
        return out

    panels = [("ground truth", r["gt"]), ("rgb", np.clip(r["rgb"], 0, 1)), ("depth", cmap("turbo", r["depth"])),
              ("normal", np.clip(r["normal_cam"] * np.array([0.5, -0.5, -0.5]) + 0.5, 0, 1) * fg[..., None])]
    if "var_map" in r:
        panels.append(("SDF variance (log)", cmap("magma", r["var_map"], log=True)))
    panels.append(("scale s (log)", cmap("viridis", r["scale_map"], log=True)))
    return panels


def save_preview(trainer, run_dir: Path, frame_index: int, tb=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = trainer.render_image(frame_index, trainer.cfg.train.preview_width)
    panels = preview_panels(r)
    if tb is not None:
        tb.images(trainer.step_i, panels)
    h, w = r["gt"].shape[:2]
    fig, axes = plt.subplots(1, len(panels), figsize=(2.2 * len(panels) * w / max(h, 1), 2.6), dpi=100)
    for ax, (title, img) in zip(axes, panels):
        ax.imshow(img)
        ax.set_title(title, fontsize=8)
        ax.axis("off")
    fig.suptitle(f"step {trainer.step_i} (stage {trainer.stage}), frame {frame_index}", fontsize=9)
    fig.tight_layout()
    path = Path(run_dir) / runs.PREVIEWS / f"step_{trainer.step_i:07d}.png"
    write_with(path, lambda p: fig.savefig(p))
    plt.close(fig)
    return path
