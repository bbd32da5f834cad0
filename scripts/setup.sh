#!/usr/bin/env bash
# One-time set-up of a fresh machine: Debian packages for headless EGL rendering,
# a .venv with the pinned dependencies, and `sms` installed in editable mode.
# `scripts/setup.sh --offline DIR` instead installs a folder made by scripts/offline_wheels.sh into the
# current Python (${PYTHON:-python3}, which has its own CUDA torch) without the network: no apt-get, no venv.
set -euo pipefail

if [ $# -gt 0 ]; then
  die() { echo "error: $*" >&2; exit 2; }
  [ "$1" = --offline ] || die "unknown option '$1'; the choices: no argument (set up .venv here) or --offline DIR"
  [ $# -ge 2 ] && [ -n "$2" ] || die "--offline needs the folder made by scripts/offline_wheels.sh (--offline DIR)"
  [ $# -eq 2 ] || die "unexpected argument '$3' after --offline $2"
  [ -d "$2" ] || die "--offline $2: no such folder"
  dir=$(cd "$2" && pwd)
  source "$(dirname "$0")/wheel_parts.sh"
  # the parts put back together, every file's sha256 checked against MANIFEST.sha256
  wp_join "$dir"
  [ -f "$dir/requirements.txt" ] || die "$dir/requirements.txt not found (make the folder with scripts/offline_wheels.sh)"
  header() { sed -n "s/^# $1: //p" "$dir/requirements.txt" | head -n1; }
  PY=${PYTHON:-python3}
  have=$("$PY" -c 'import sys; print("%d.%d" % sys.version_info[:2])') || die "$PY does not run (PYTHON=... names the interpreter)"
  [ "$have" = "$(header python)" ] || die "$dir holds wheels for Python $(header python), $PY is Python $have (make it again with --python $have)"
  # torch is not in the folder: it has to be there already
  torch=$("$PY" -c 'import importlib.metadata as m; print(m.version("torch"))' 2>/dev/null) \
    || die "$PY has no torch: install its CUDA torch first (the folder leaves torch out)"
  echo "installing $dir into $PY (Python $have, torch $torch)"
  export PIP_DISABLE_PIP_VERSION_CHECK=1
  "$PY" -m pip install -q --no-index --find-links "$dir" -r "$dir/requirements.txt"
  # sms pins torch; --no-deps keeps the torch that is there
  "$PY" -m pip install -q --no-index --no-deps --force-reinstall "$dir/$(header sms)"
  echo "installed sms with extras $(header extras); check it with: $PY -m sms.describe"
  exit 0
fi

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
