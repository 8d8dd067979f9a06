"""User-facing errors.

Anything a user can cause (bad files, bad options) is raised as `NeudonError`; the CLI prints its message
as one line and exits with code 2, never with a traceback.
"""

from __future__ import annotations


class NeudonError(Exception):
    """An error caused by input or options; the message names the file and the problem."""

    exit_code = 2


class InputError(NeudonError):
    """Unreadable, missing or inconsistent input files."""


class ConfigError(NeudonError):
    """Unknown preset / profile / `--set` key, or a checkpoint from another config."""


class TrainingError(NeudonError):
    """Training could not continue (e.g. repeated NaNs); the last good checkpoint is intact."""
