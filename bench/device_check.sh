#!/usr/bin/env bash
# The GPU check of the MuJoCo Warp backend (issue 20), one prepared script of under 8 minutes:
#   1. the warp tests on cuda (SMS_WARP_DEVICE=cuda: the backend's own tests, their composer side on the CPU);
#   2. `bench.warp` at 1,024 and 4,096 worlds (reach and walk on myolegs: physics, the env step, a full reset from a
#      bank of 1,024 starts, and whether the step and the reset ran as CUDA graphs);
#   3. a 5-minute walk training on myolegs at 4,096 worlds with the many-worlds learner preset
#      (`+experiment=many_worlds`), printing frames/s and the return curve (history.json).
# On a machine without a CUDA GPU it says so in one line and exits 0; a missing dependency exits 1 naming it.
# Needs the project installed
# (`make setup`); results go to $OUT (or runs/device_check).
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
# A missing dependency is a failure, not a missing GPU (issue 30): import everything the check uses first.
if ! err=$("$PY" -c "import torch, sms, mujoco, mujoco_warp, warp" 2>&1); then
  echo "device_check: the project is not installed for $PY: $(echo "$err" | tail -1)" >&2
  exit 1
fi
if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
  echo "device_check: no CUDA GPU on this machine (torch.cuda.is_available() is False): nothing measured"
  exit 0
fi
OUT=${OUT:-runs/device_check}
mkdir -p "$OUT"
export MUJOCO_GL=egl OMP_NUM_THREADS=1 PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
echo "== 1. warp tests on cuda"
SMS_WARP_DEVICE=cuda timeout 150 "$PY" -m pytest -q -x tests/test_warp.py -k "partial or nan or check_env or delay" \
  2>&1 | tail -5 | tee "$OUT/tests.txt"
echo "== 2. bench.warp at 1,024 and 4,096 worlds"
timeout 150 "$PY" -m bench.warp --tasks reach,walk --worlds 1024,4096 --steps 20 --device cuda --reset-bank 1024 \
  2>&1 | tail -6 | tee "$OUT/bench_warp.txt"
echo "== 3. walk on myolegs, 4,096 worlds, 5 minutes"
timeout 420 "$PY" -m sms.train +task=walk body=myolegs +experiment=many_worlds device=cuda +stage=1 \
  run_dir="$OUT/walk" collector.max_seconds=300 logger.progress_bar=false 2>&1 | tail -3 | tee "$OUT/train.txt"
"$PY" - "$OUT/walk/history.json" <<'PYEOF' | tee "$OUT/curve.txt"
import json, sys
rows = json.load(open(sys.argv[1]))
for r in rows:
    print(f"frames {r['frames']:>10.0f}  fps {r.get('fps', float('nan')):>10.0f}  return {r.get('episode_return', float('nan')):8.2f}"
          f"  length {r.get('episode_length', float('nan')):6.1f}")
PYEOF
