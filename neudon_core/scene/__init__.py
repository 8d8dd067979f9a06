"""Scenes: the model (`scene.json`, cameras, normalisation, pixels) and, in `formats`, the readers and writers of
existing dataset layouts. SfM from photos lives in `neudon_core.sfm`, the built-in scenes in `neudon_core.synthetic`."""

from .model import Camera, Frame, Normalization, Scene, validate

__all__ = ["Camera", "Frame", "Normalization", "Scene", "validate"]
