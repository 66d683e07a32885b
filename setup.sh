#!/usr/bin/env bash
# Sets rimbench up on a fresh machine: the system libraries for headless rendering, a virtual
# environment in .venv, the CPU build of torch, the exact versions of requirements.lock, then
# rimbench itself (a regular, non-editable install). The lock holds the test tools and Ray
# (the rimbench[ray] extra: `--backend ray`, whose tests run with the suite) and imageio-ffmpeg
# (the rimbench[video] extra: H.264 episode videos) too; `--test` is
# accepted for the README's test command.
#
# GPU users: install your CUDA build of torch into .venv first (for example
# `.venv/bin/pip install torch --index-url https://download.pytorch.org/whl/cu128`); an
# installed torch is kept. The lock is for CPython 3.11 on Linux x86_64; another Python
# installs from pyproject.toml's ranges instead, and says so.
set -euo pipefail
cd "$(dirname "$0")"

# Headless OpenGL: Mesa's EGL with the llvmpipe software rasteriser (no GPU, no display).
missing=()
if command -v dpkg >/dev/null 2>&1; then
  for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}" >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
pip=(.venv/bin/python -m pip --disable-pip-version-check -q)
# torch first, so that the package's torch range is already met by a CPU build.
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  "${pip[@]}" install torch==2.13.0 ||
    "${pip[@]}" install torch --index-url https://download.pytorch.org/whl/cpu
fi
if .venv/bin/python -c 'import platform, sys; sys.exit(sys.version_info[:2] != (3, 11) or platform.machine() != "x86_64")'; then
  "${pip[@]}" install -r requirements.lock
  "${pip[@]}" install --no-deps .
else
  echo "setup: requirements.lock is for CPython 3.11 on x86_64; installing from pyproject.toml's ranges"
  "${pip[@]}" install ".[test,ray,video]"
fi
echo "setup: rimbench installed in $(pwd)/.venv"
