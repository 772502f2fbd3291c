#!/usr/bin/env bash
# Set up everything varstudy needs on a fresh Debian machine, idempotently:
# the rendering libraries dm-control needs without a GPU, a virtualenv in .venv,
# the pinned CPU torch and the project with its dev extras.
set -euo pipefail
cd "$(dirname "$0")/.."
say() { printf '\033[1m[setup]\033[0m %s\n' "$*"; }
die() { printf '\033[31m[setup] error:\033[0m %s\n' "$*" >&2; exit 1; }

PY=${PYTHON:-python3}
command -v "$PY" >/dev/null || die "no $PY on PATH; install Python 3.11 or newer"
"$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' || die "$PY is older than 3.11"
[ -w . ] || die "no write access to $(pwd); clone varstudy somewhere you can write"

# Software OpenGL for dm-control's renderer (OSMesa and Mesa's EGL).
need_apt=()
for lib in libOSMesa.so.8 libEGL.so.1 libGL.so.1; do
  ldconfig -p | grep -q "$lib" || need_apt+=("$lib")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  say "installing rendering libraries (${need_apt[*]}) from Debian's packages"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq || die "apt-get update failed: no network to Debian's package index?"
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
    libosmesa6 libegl1 libgl1 libglfw3 libegl-mesa0 >/dev/null || die "apt-get install of the Mesa libraries failed"
else
  say "rendering libraries present"
fi

if [ ! -x .venv/bin/python ]; then
  say "creating the virtualenv .venv"
  "$PY" -m venv .venv || die "could not create .venv (is python3-venv installed?)"
fi
# pip warns about every optional local index that this machine lacks; keep real errors only.
quiet_pip() { .venv/bin/pip "$@" 2> >(grep -v "WARNING: Location" >&2); }
STAMP=.venv/.varstudy-installed
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  say "installing torch 2.13.0 (CPU build where one lies on disk) and the project"
  quiet_pip install -q --upgrade pip >/dev/null || die "pip could not reach the package index"
  quiet_pip install -q "torch==2.13.0" || die "pip install torch==2.13.0 failed (no network to the package index?)"
  quiet_pip install -q -e ".[dev]" || die "pip install -e .[dev] failed (no network to the package index?)"
  touch "$STAMP"
else
  say "virtualenv up to date"
fi
say "ready: .venv/bin/varstudy"
