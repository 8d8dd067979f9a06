"""The method as data and functions of the step: the run config (profiles -> presets -> --set), its
schedules (learning rates, scale bound, variance cap, loss ramps) and the two stages. Below training,
meshing and evaluation, so a trained run can be read back without importing the trainer."""
