"""Scenes: the model (`scene.json`), readers for existing formats, SfM `prepare`, the synthetic generator."""

from .model import Camera, Frame, Normalization, Scene, validate

__all__ = ["Camera", "Frame", "Normalization", "Scene", "validate"]
