"""Meshing: narrow-band marching cubes on any SDF field, PLY output with colours and variance."""

from .components import largest_component
from .narrowband import CallableField, MeshConfig, MeshResult, NoSurfaceError, extract_mesh, extract_mesh_config
from .ply import read_ply, write_ply
from .runs import load_run_field, mesh_run

__all__ = [
    "CallableField",
    "MeshConfig",
    "MeshResult",
    "NoSurfaceError",
    "extract_mesh",
    "extract_mesh_config",
    "largest_component",
    "load_run_field",
    "mesh_run",
    "read_ply",
    "write_ply",
]
