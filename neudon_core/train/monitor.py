"""TensorBoard scalars and preview images of a run, written beside log.jsonl (RUN/tensorboard/).

Why: "how do I watch training" is the common question of nerfstudio and Neuralangelo users, and
`tensorboard --logdir runs/` is the habit they bring; log.jsonl stays the record neudon itself reads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..runs import TENSORBOARD as FOLDER

# log.jsonl key -> TensorBoard tag; what is not listed goes under "train/"
_GROUPS = {"loss": "loss/total", "psnr": "train/psnr", "lr_fg": "lr/fields", "lr_prop": "lr/proposal",
           "s_bound": "scale/bound", "s_mean": "scale/mean", "s_free": "scale/share_below_bound",
           "var_mean": "variance/mean", "var_raw_mean": "variance/asked", "var_cap": "variance/bound",
           "s_it": "speed/s_per_it", "stage": "train/stage", "mc_share": "speed/mc_colour_share",
           "noise_sigma": "variance/image_noise"}
_LOSS_TERMS = ("rgb", "eikonal", "nll", "bias", "interlevel", "mask", "curvature", "smooth", "depth", "normal",
               "points", "ncc", "warp", "ambiguity", "backdrop", "manhattan", "bg_distortion")


def tag_of(key: str) -> str:
    if key in _GROUPS:
        return _GROUPS[key]
    if key in _LOSS_TERMS:
        return f"loss/{key}"
    return f"train/{key}"


class TensorBoardLog:
    """A SummaryWriter that never stops a fit: without the tensorboard package it is off, with a note."""

    def __init__(self, run_dir: Path, start_step: int, enabled: bool = True):
        self.writer = None
        self.note = ""
        if not enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as e:  # tensorboard is a dependency; a stripped install still trains
            self.note = f"TensorBoard off ({str(e).splitlines()[0][:80]})"
            return
        # purge_step: after a resume, events the killed session wrote past the checkpoint are dropped (the
        # checkpoint's own step stays logged, as in log.jsonl)
        self.writer = SummaryWriter(str(Path(run_dir) / FOLDER), purge_step=start_step + 1 if start_step > 0 else None)

    def scalars(self, step: int, rec: dict[str, Any]) -> None:
        if self.writer is None:
            return
        for k, v in rec.items():
            if k == "step" or isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                continue
            self.writer.add_scalar(tag_of(k), float(v), step)

    def images(self, step: int, panels: list[tuple[str, np.ndarray]]) -> None:
        if self.writer is None:
            return
        for title, img in panels:
            tag = "preview/" + title.split(" (")[0].replace(" ", "_")
            self.writer.add_image(tag, np.clip(np.asarray(img, np.float32), 0, 1), step, dataformats="HWC")

    def evaluation(self, step: int, psnr: float | None, psnr_mask: float | None) -> None:
        if self.writer is None:
            return
        for tag, v in (("eval/psnr_held_out", psnr), ("eval/psnr_held_out_in_masks", psnr_mask)):
            if v is not None and np.isfinite(v):
                self.writer.add_scalar(tag, float(v), step)

    def flush(self) -> None:
        if self.writer is not None:
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
