#!/usr/bin/env bash
# Sets rimbench up on a fresh machine: the system libraries for headless rendering, a virtual
# environment in .venv, the CPU build of torch, then rimbench itself (a regular, non-editable
# install). `bash setup.sh --test` also installs what the tests need.
set -euo pipefail
cd "$(dirname "$0")"
extras=""
[ "${1:-}" = "--test" ] && extras="[test]"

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
"${pip[@]}" install ".${extras}"
echo "setup: rimbench installed in $(pwd)/.venv"
