"""Help strings shared by several commands (kept light: no torch import for `--help`)."""

# tests/test_cli.py checks this names every preset of neudon_core.train.config.PRESETS
PRESET_HELP = ("neudonatello (default: the paper's method), ambiguity (ours), baseline, n, na, position, "
               "position+direction, volsdf, neus, neuralangelo")
