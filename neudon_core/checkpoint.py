"""Checkpoints (atomic, `weights_only=True`-safe) and the trained surface for the mesher / evaluator."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from .atomic import write_with
from .errors import ConfigError, InputError
from .runs import CONFIG, RUN_INFO, check_run, checkpoint_path, read_run_info
from .method.config import RESUME_FREE, Config, config_diff


def rng_state() -> dict[str, Any]:
    """The CPU generator's state, and the CUDA generators' where CUDA is in use (asking for them otherwise would
    start CUDA on every visible GPU of a CPU run)."""
    st: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        st["cuda"] = torch.cuda.get_rng_state_all()
    return st


def set_rng_state(st: dict[str, Any]) -> None:
    """States are CPU byte tensors whatever the checkpoint was loaded onto; a run resumed with fewer visible GPUs
    than it was saved with restores those it has."""
    torch.set_rng_state(st["torch"].cpu())
    if "cuda" in st and torch.cuda.is_available():
        for i, s in enumerate(list(st["cuda"])[: torch.cuda.device_count()]):
            torch.cuda.set_rng_state(s.cpu(), i)


def save_checkpoint(path: Path, fields, optimizer, step: int, cfg: Config, extra: dict | None = None) -> Path:
    """Temp file + rename: an interrupted save never replaces a good checkpoint."""
    obj = {
        "format": "neudon-checkpoint",
        "step": int(step),
        "config": json.dumps(cfg.to_dict(), sort_keys=True),
        "fields": fields.state_dict(),
        "optimizer": optimizer.state_dict(),
        "rng": rng_state(),
        "extra": extra or {},
    }
    return write_with(path, lambda p: torch.save(obj, p))


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Onto the CPU, whatever the training device: `load_state_dict` copies onto the parameters' device, and
    the generator states must be CPU tensors (a CUDA map_location made every resume on a GPU fail)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: checkpoint file is missing")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        first = (str(e).splitlines() or ["empty or truncated file"])[0][:120]
        raise InputError(f"{path}: unreadable checkpoint ({type(e).__name__}: {first})") from None
    if not isinstance(ck, dict) or ck.get("format") != "neudon-checkpoint":
        raise InputError(f"{path}: not a neudon checkpoint")
    return ck


def check_same_config(path: Path, ck: dict[str, Any], cfg: Config) -> None:
    saved = Config.from_dict(json.loads(ck["config"]))
    if saved.model.appearance == "auto":  # saved before the choice was resolved: such runs had the codes
        saved.model.appearance = "codes"
    diff = {k: v for k, v in config_diff(saved, cfg).items() if k not in RESUME_FREE}
    if saved.preset != cfg.preset:
        diff["preset"] = (saved.preset, cfg.preset)
    if diff:
        keys = ", ".join(f"{k} ({a} vs {b})" for k, (a, b) in list(diff.items())[:6])
        raise ConfigError(f"{path}: checkpoint was trained with another config; differs in {keys}")


class TrainedSurface:
    """A trained run as a `SurfaceField`: batched, normalised coordinates, no grad needed by callers."""

    def __init__(self, fields, device: torch.device, chunk: int = 65536):
        self.fields = fields.eval()
        self.device = device
        self.chunk = chunk

    def _chunks(self, x: torch.Tensor):
        x = x.to(self.device, torch.float32)
        for i in range(0, x.shape[0], self.chunk):
            yield x[i : i + self.chunk]

    @torch.no_grad()
    def sdf(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.fields.geometry.sdf(c) for c in self._chunks(x)]) if x.shape[0] else x.new_zeros(0)

    @torch.no_grad()
    def sdf_grad(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fs, gs = [], []
        for c in self._chunks(x):
            f, _, _, g = self.fields.geometry.forward_with_grad(c)
            fs.append(f)
            gs.append(g)
        return torch.cat(fs), torch.cat(gs)

    @torch.no_grad()
    def color(self, x: torch.Tensor, normal: torch.Tensor) -> torch.Tensor:
        out = []
        normal = normal.to(self.device, torch.float32)
        for i, c in enumerate(self._chunks(x)):
            n = normal[i * self.chunk : (i + 1) * self.chunk]
            _, z, _ = self.fields.geometry(c)
            out.append(self.fields.color(c, z, n, -n, None))
        return torch.cat(out)

    @torch.no_grad()
    def variance(self, x: torch.Tensor) -> torch.Tensor:
        out = []
        for c in self._chunks(x):
            _, _, feats = self.fields.geometry(c)
            v = self.fields.variance(c, feats)
            out.append(torch.zeros(c.shape[0], device=self.device) if v is None else v)
        return torch.cat(out)


def load_fields(run_dir: str | Path, device: torch.device | str | None = None):
    """-> (fields, config, scene, checkpoint dict) of a run folder."""
    from .device import pick_device
    from .fields.fieldset import FieldSet
    from .scene.model import Scene
    from .method.schedules import var_cap

    run_dir = check_run(run_dir)
    dev = pick_device(None if device is None else str(device))
    info = read_run_info(run_dir)
    cfg = Config.load(run_dir / CONFIG)
    if not isinstance(info.get("scene"), str):
        raise InputError(f"{run_dir / RUN_INFO}: names no scene (\"scene\": the scene folder it was trained on)")
    scene = Scene.load(info["scene"], check_files=False)
    ck = load_checkpoint(checkpoint_path(run_dir))
    n_train = len(scene.split_indices("train"))
    fields = FieldSet(cfg, n_train, scene.kind, final_var_cap=var_cap(cfg, cfg.train.iters)).to(dev)
    try:
        fields.load_state_dict(ck["fields"])
    except RuntimeError as e:
        raise ConfigError(f"{checkpoint_path(run_dir)}: checkpoint does not match {run_dir / CONFIG} ({(str(e).splitlines() or [type(e).__name__])[0][:160]})") from None
    return fields, cfg, scene, ck


def load_surface_field(run_dir: str | Path, device: torch.device | str | None = None):
    """-> (SurfaceField of the trained run, Scene)."""
    fields, _, scene, _ = load_fields(run_dir, device)
    dev = next(fields.parameters()).device
    return TrainedSurface(fields, dev), scene
