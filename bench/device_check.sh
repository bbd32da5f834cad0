#!/usr/bin/env bash
# The GPU check of the MuJoCo Warp backend, one prepared script of under 9 minutes (kernel compilation included):
#   1. the warp tests on cuda (SMS_WARP_DEVICE=cuda: the backend's own tests, their composer side on the CPU);
#   2. `python -m bench.device_check`: one JSON line per figure (compile times per scene; world-steps/s and control
#      steps/s of walk on myolegs at 1,024 and 4,096 worlds and on sms_human at 1,024, with a full and a one-world
#      reset from a bank of starts and whether the step and the reset ran as CUDA graphs; both eyes' render,
#      foveation and CNN frames/s; a 150 s walk training at 4,096 worlds with +experiment=many_worlds, its steady
#      frames/s beside the physics-only rate; the peak GPU memory of each part).
# SMS_DEVICE_CHECK_ON_CPU=1 runs step 2 on warp's CPU device at tiny sizes (`--tiny`): every step end to end here,
# before a GPU hour is spent on it.  Without a CUDA GPU (and without that variable) it says so and exits 0; a
# missing dependency exits 1 naming it; a failed part exits 1 after the others ran.
# Needs the project installed (`make setup`, or scripts/setup.sh --offline DIR); results go to $OUT
# (default runs/device_check): tests.txt, device_check.jsonl, gpu.txt.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python3
# A missing dependency is a failure, not a missing GPU: import everything the check uses first.
if ! err=$("$PY" -c "import torch, sms, mujoco, mujoco_warp, warp" 2>&1); then
  echo "device_check: the project is not installed for $PY: $(echo "$err" | tail -1)" >&2
  exit 1
fi
OUT=${OUT:-runs/device_check}
export MUJOCO_GL=egl OMP_NUM_THREADS=1 PYTHONUNBUFFERED=1
if [ "${SMS_DEVICE_CHECK_ON_CPU:-0}" = "1" ]; then
  mkdir -p "$OUT"
  echo "== device_check on warp's CPU device, tiny sizes"
  timeout 520 "$PY" -m bench.device_check --device cpu --tiny | tee "$OUT/device_check.jsonl"
  exit "${PIPESTATUS[0]}"
fi
if ! "$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
  echo "device_check: no CUDA GPU on this machine (torch.cuda.is_available() is False): nothing measured"
  exit 0
fi
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
echo "== 1. warp tests on cuda"
SMS_WARP_DEVICE=cuda timeout 100 "$PY" -m pytest -q -x tests/test_warp.py -k "partial or nan or check_env or delay" \
  2>&1 | tail -5 | tee "$OUT/tests.txt"
echo "== 2. bench.device_check on cuda"
timeout 420 "$PY" -m bench.device_check --device cuda | tee "$OUT/device_check.jsonl"
exit "${PIPESTATUS[0]}"
