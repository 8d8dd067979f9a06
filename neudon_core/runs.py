"""The run folder written by `neudon fit` and read by `neudon mesh` / `neudon eval` / `neudon demo`.

Layout (one place, so every command agrees):
    RUN/config.json            resolved training config
    RUN/run.json               scene path, preset, profile, step, status
    RUN/checkpoints/last.pt    newest checkpoint (atomic; torch.load(weights_only=True) safe)
    RUN/log.jsonl              one JSON object per logged step
    RUN/previews/              held-out-view PNGs (rgb / depth / normal / uncertainty / scale)
    RUN/tensorboard/           TensorBoard event files: the log's scalars and the previews
    RUN/mesh.ply               default output of `neudon mesh RUN`
    RUN/eval/                  default output of `neudon eval RUN`
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import InputError
from .jsonfile import read_json

CONFIG = "config.json"
RUN_INFO = "run.json"
CHECKPOINTS = "checkpoints"
LAST = "last.pt"
LOG = "log.jsonl"
PREVIEWS = "previews"
TENSORBOARD = "tensorboard"
MESH = "mesh.ply"
EVAL = "eval"


def checkpoint_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / CHECKPOINTS / LAST


def check_run(run_dir: str | Path, need_checkpoint: bool = True) -> Path:
    """Validate that `run_dir` is a run folder (and has a checkpoint); one clear error otherwise."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: run folder does not exist")
    if not (run_dir / RUN_INFO).is_file():
        raise InputError(f"{run_dir}: not a neudon run folder (no {RUN_INFO}; create one with `neudon fit`)")
    if need_checkpoint and not checkpoint_path(run_dir).is_file():
        raise InputError(f"{run_dir}: run has no checkpoint yet ({CHECKPOINTS}/{LAST} is missing)")
    return run_dir


def read_run_info(run_dir: str | Path) -> dict[str, Any]:
    return read_json(Path(run_dir) / RUN_INFO, "run info")


def read_log(run_dir: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """(line, record) for each line of RUN/log.jsonl that holds a JSON object; a damaged line (bad UTF-8, not
    JSON, not an object: a kill mid-write, a hand edit) is skipped, a missing log is empty."""
    try:
        lines = (Path(run_dir) / LOG).read_text(errors="replace").splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        try:
            rec = json.loads(line)
        except (ValueError, RecursionError):
            continue
        if isinstance(rec, dict):
            out.append((line, rec))
    return out
