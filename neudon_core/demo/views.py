"""Pictures of a trained run on a held-out view: RGB, depth, normals and SDF uncertainty as separate PNGs.

Reuses the trainer's own image renderer and panel colouring (`train.previews.preview_panels`), so the demo
shows exactly what `neudon fit` previews show, one picture per file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..scene.images import write_image

# panel title in train.previews -> file name in the report
PANEL_FILES = {
    "ground truth": "view_gt.png",
    "rgb": "view_rgb.png",
    "depth": "view_depth.png",
    "normal": "view_normal.png",
    "SDF variance (log)": "view_uncertainty.png",
}


def render_held_out(run_dir: str | Path, frame_index: int | None = None, width: int = 0, device: str | None = None) -> tuple[int, dict[str, np.ndarray]]:
    """(frame index, the trainer's render_image() maps) of a held-out frame of a trained run."""
    from ..train.trainer import Trainer

    trainer = Trainer.from_run(run_dir, device)
    if frame_index is None:
        frame_index = (trainer.scene.split_indices("test") or trainer.scene.split_indices("train"))[0]
    return frame_index, trainer.render_image(frame_index, width)


def save_view_pngs(maps: dict[str, np.ndarray], out_dir: str | Path) -> dict[str, Path]:
    """One PNG per panel (names in PANEL_FILES); the uncertainty one only when the run has phi_u."""
    from ..train.previews import preview_panels

    out = Path(out_dir)
    written: dict[str, Path] = {}
    for title, img in preview_panels(maps):
        name = PANEL_FILES.get(title)
        if name is None:
            continue
        written[name.removeprefix("view_").removesuffix(".png")] = write_image(out / name, np.clip(img, 0.0, 1.0))
    return written


def view_psnr(maps: dict[str, np.ndarray]) -> float:
    from ..report.heldout_views import psnr

    return psnr(maps["rgb"], maps["gt"])
