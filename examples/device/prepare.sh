#!/usr/bin/env bash
# Run here, before the device check: the device machine has no open3d (and no package index to install it),
# and the synthetic renderer needs it, so the scenes the check trains on are made here into .device/
# (ignored by git; the check's `run` call carries it).
set -euo pipefail
cd "$(dirname "$0")/../.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
python3 - <<'PY'
from pathlib import Path

from neudon_core.bench.step import builtin_scene
from neudon_core.synthetic.scenes import generate_scene

root = Path(".device")
print("bench scene:", builtin_scene(root))  # bench step's and bench parity's 12-view 96x96 object
nomask = root / "demo_nomask"  # bench real's demo_nomask: the demo object, 64 views of 160x160, no masks
if not (nomask / "scene.json").is_file():
    generate_scene(nomask, "object", None, None, None, progress=False, masks=False)
print("fit scene:", nomask)
room = root / "bench_room"  # a small room for bench parity: the indoor paths (box start, room background, tier)
if not (room / "scene.json").is_file():
    generate_scene(room, "room", 12, 96, 72, progress=False)
print("room:", room)
PY
du -sh .device
