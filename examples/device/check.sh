#!/usr/bin/env bash
# The prepared GPU check: CUDA correctness and speed of the training step and of mesh extraction (issue 16,
# acceptance 2: `neudonatello` / `baseline` s/it at the paper profile). Run examples/device/prepare.sh here
# first, then on the device machine, from the repository root:
#     run(command="bash examples/device/check.sh", carry=[".device"], timeout_s=450)
# The parts run most important first, each under its own time limit (900 s if every one ran out; the GPU
# times are not known yet, so the call's limit may cut the last part: its log still comes back). PARTS selects parts
# for a rerun, e.g. PARTS=step,mesh. Everything lands in $OUT: log.txt, step.json, parity.json,
# parity-paper.json, parity-room.json, fit.json, mesh.json, profile.txt (the device tool brings back 8 at most). DEVICE, MESH_RES and FIT_ARGS exist for a dry run
# on a CPU: DEVICE=cpu MESH_RES=256 FIT_ARGS="--iters 40" bash examples/device/check.sh
set -uo pipefail
OUT=${OUT:-device-out}
mkdir -p "$OUT"
PARTS=${PARTS:-env,tests,step,parity,fit,mesh,profile}
DEVICE=${DEVICE:-cuda} MESH_RES=${MESH_RES:-2048} FIT_ARGS=${FIT_ARGS:---iters 1500}
SCENE=$PWD/.device/bench_scene
FIT_SCENE=$PWD/.device/demo_nomask
ROOM=$PWD/.device/bench_room
RUN=${TMPDIR:-/tmp}/neudon-device-run
export PYTHONUNBUFFERED=1 PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" NEUDON_PARITY_SCENE=$SCENE
log=$OUT/log.txt
NEUDON=(python3 -c "from neudon_cli.app import main; main()")  # no console script without a pip install there
has() { [[ ",$PARTS," == *",$1,"* ]]; }
part() { echo "== $1 ($(date +%T))" | tee -a "$log"; }
if [[ ! -f $SCENE/scene.json || ! -f $FIT_SCENE/scene.json || ! -f $ROOM/scene.json ]]; then
    echo "no .device/ scenes: run examples/device/prepare.sh first and carry .device" | tee -a "$log"
    exit 2
fi
if has env; then
    part env
    { nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
      python3 -c "import torch, numba; print('torch', torch.__version__, 'cuda', torch.version.cuda, \
'available', torch.cuda.is_available(), 'numba', numba.__version__)"
      nproc; git log -1 --format='commit %h %s' 2>/dev/null; } 2>&1 | tee -a "$log"
fi
if has tests; then  # the CUDA tests of the suite (they skip without CUDA, so CI never runs them)
    part tests
    timeout 90 python3 -m pytest -q -p no:cacheprovider tests/fields/test_encoding.py \
        tests/bench/test_bench_parity.py -k cuda -rs 2>&1 | tail -n 15 | tee -a "$log"
fi
if has step; then  # acceptance 2: the ratio at the paper profile, the cpu profile's beside it
    part step
    timeout 120 "${NEUDON[@]}" bench step --scene "$SCENE" --profiles cpu,paper --presets baseline,neudonatello \
        --steps 10 --device "$DEVICE" -o "$OUT/step.json" 2>&1 | tail -n 14 | tee -a "$log"
fi
if has parity; then  # the paper profile's step on CUDA against the CPU kernels, from the same weights
    part parity
    timeout 120 "${NEUDON[@]}" bench parity --scene "$SCENE" --profiles cpu --warm 10 --device "$DEVICE" \
        --presets baseline,neudonatello,ambiguity,neuralangelo,geo-neus,neuralwarp -o "$OUT/parity.json" 2>&1 | grep -E "over|parity|wrote|rror" | tee -a "$log"
    timeout 150 "${NEUDON[@]}" bench parity --scene "$SCENE" --profiles paper --warm 5 --device "$DEVICE" \
        -o "$OUT/parity-paper.json" 2>&1 | grep -E "over|parity|wrote|rror" | tee -a "$log"
    timeout 60 "${NEUDON[@]}" bench parity --scene "$ROOM" --profiles cpu --warm 10 --device "$DEVICE" \
        --presets neudonatello,manhattan -o "$OUT/parity-room.json" 2>&1 | grep -E "over|parity|wrote|rror" | tee -a "$log"
fi
if has fit; then  # 1500 iterations of the cpu profile on CUDA: the CPU's held-out PSNR for the same is in benchmarks.md
    part fit
    rm -rf "$RUN"
    timeout -s INT 150 "${NEUDON[@]}" fit "$FIT_SCENE" -o "$RUN" --profile cpu --device "$DEVICE" --no-tensorboard \
        $FIT_ARGS 2>&1 | tail -n 12 | tee -a "$log"
    [[ -f $RUN/run.json ]] && cp "$RUN/run.json" "$OUT/fit.json"
fi
if has mesh; then  # narrow-band marching cubes at 2048^3 on CUDA, of the fitted run (or an analytic field)
    part mesh
    if [[ -f $RUN/run.json ]]; then src=(--run "$RUN"); else src=(--field sphere); fi
    timeout 90 "${NEUDON[@]}" bench mesh "${src[@]}" --res "$MESH_RES" --compare-res 256 --device "$DEVICE" -o "$OUT/mesh.json" \
        2>&1 | tail -n 22 | tee -a "$log"
fi
if has profile; then  # where a paper-profile step's GPU time goes, both presets (for acceptance 2's ratio)
    part profile
    for preset in baseline neudonatello; do
        timeout 60 python3 examples/device/profile_step.py "$SCENE" "$preset" paper "$DEVICE" 2>&1 \
            | grep -v USDT >> "$OUT/profile.txt"
    done
    grep "^==" "$OUT/profile.txt" | tee -a "$log"
fi
part done
