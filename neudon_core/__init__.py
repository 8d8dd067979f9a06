"""neudon core: all logic behind the `neudon` CLI (scenes, fields, training, meshing, evaluation)."""

__version__ = "0.1.0"
