"""Help strings shared by several commands (kept light: no torch import for `--help`)."""

from typing import Literal

# tests/test_cli.py checks this names every preset of neudon_core.train.config.PRESETS
PRESET_HELP = ("neudonatello (default: the paper's method), ambiguity (ours), baseline, n, na, position, "
               "position+direction, volsdf, neus, neuralangelo, geo-neus, neuralwarp, monosdf (MonoSDF-Grid: uses the scene's depth maps as priors)")

# Choices shown in --help as <a|b|c> and checked by typer (a Literal annotation: anything else is a usage
# error, exit 2); tests/test_cli.py keeps them equal to the core's lists.
FormatName = Literal["colmap", "transforms", "nerfstudio", "instant-ngp", "blender", "dtu", "neus", "scannetpp", "tnt"]
KindName = Literal["object", "indoor", "outdoor"]
ProfileName = Literal["paper", "cpu"]
BgModelName = Literal["none", "constant", "nerf++"]
