"""`neudon demo`: the whole pipeline (synthetic scene, fit, mesh, eval) on one call, with a report folder."""

from .config import THRESHOLDS, DemoConfig
from .pipeline import DemoResult, EntryResult, fit_mesh_eval, run_demo

__all__ = ["THRESHOLDS", "DemoConfig", "DemoResult", "EntryResult", "fit_mesh_eval", "run_demo"]
