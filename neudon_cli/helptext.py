"""Help strings shared by several commands (kept light: no torch import for `--help`)."""

from typing import Literal



def preset_help() -> str:
    """--preset's help, from the registry (neudon_core.presets: data only, no torch) as it is when the app is built."""
    from neudon_core.presets import preset_help as registry_help

    return "method variant. " + registry_help()


def preset_metavar() -> str:
    from neudon_core.presets import preset_names

    return "<" + "|".join(preset_names()) + ">"

# Choices shown in --help as <a|b|c> and checked by typer (a Literal annotation: anything else is a usage
# error, exit 2); tests/cli/test_cli.py keeps them equal to the core's lists.
FormatName = Literal["colmap", "transforms", "nerfstudio", "instant-ngp", "blender", "dtu", "neus", "scannetpp", "tnt"]
KindName = Literal["object", "indoor", "outdoor"]
ProfileName = Literal["paper", "cpu"]
BgModelName = Literal["none", "constant", "nerf++"]
AppearanceName = Literal["codes", "none"]
