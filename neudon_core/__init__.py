"""neudon core: all logic behind the `neudon` CLI (scenes, fields, training, meshing, evaluation).

Layers, lowest first; a module imports only its own layer and those below (tests/test_layers.py):

    demo, bench            the built-in demo and the benchmarks (never each other)
    pipeline               fit -> mesh -> eval of one entry, as functions
    report                 pictures and tables of results
    train | mesh | evaluate  training; marching cubes and exports; metrics (kept apart from each other)
    render                 volume rendering of the fields along rays
    scene, fields, optim   the scene model, readers and SfM; the neural fields; the lazy optimiser
    errors, atomic, progress, memory, device, presets, runs, raycast   shared basics and plain data

Known crossing still to move: `mesh` and `evaluate` load a trained field through `train.checkpoint`.
"""

__version__ = "0.1.0"
