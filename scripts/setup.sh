#!/usr/bin/env bash
# One-time set-up of a fresh machine: Debian packages for headless EGL rendering,
# a .venv with the pinned dependencies, and `sms` installed in editable mode.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "installing Debian packages: ${need[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}"
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# (the optional loggers and the MuJoCo Warp backend too, so that their tests run: `pip install '.[tensorboard]'`,
# `'.[wandb]'`, `'.[warp]'` elsewhere)
.venv/bin/python -m pip install -q -e '.[test,bench,tensorboard,wandb,warp]'
