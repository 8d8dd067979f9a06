"""Training: config (profiles, presets), losses, the two-stage trainer, checkpoints."""

from ..method.config import Config, config_diff, resolve_config
from .trainer import FitResult, fit

__all__ = ["Config", "FitResult", "config_diff", "fit", "resolve_config"]
