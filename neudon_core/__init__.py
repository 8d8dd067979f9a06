"""neudon core: all logic behind the `neudon` CLI (scenes, fields, training, meshing, evaluation).

Layers, lowest first; a module imports only its own layer and those below (tests/project/test_layers.py):

    demo, bench            the built-in demo and the benchmarks (never each other)
    pipeline               fit -> mesh -> eval of one entry, as functions
    report                 pictures and tables of results
    train | mesh | evaluate  training; marching cubes and exports; metrics (kept apart from each other)
    render, checkpoint, synthetic, sfm   volume rendering along rays; checkpoints and a trained run as a
                           field; the built-in scenes with ground truth; structure from motion (pycolmap)
    scene, fields, method, optim   the scene model and its formats (readers, writers); the neural fields;
                           the run config with its schedules and stages; the lazy optimiser
    errors, atomic, progress, memory, device, presets, runs, raycast   shared basics and plain data
"""

__version__ = "0.1.0"
