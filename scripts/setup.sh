#!/usr/bin/env bash
# One set-up path for a fresh machine: find Python >= 3.12, install the Debian packages the stack
# needs (when root with apt), create .venv and install the project with its test extras.
# Idempotent: a second run only checks a stamp and returns within seconds.
#
# Usage: scripts/setup.sh            (prints where the venv is; safe to run repeatedly)
# Env:   SRVT_PYTHON=/path/to/python   use this interpreter instead of searching
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.srvt-setup-stamp"

say() { printf '[setup] %s\n' "$*" >&2; }

# --- Debian packages -----------------------------------------------------------------------
# libusb-1.0-0: open3d; libegl*/libgl*: MuJoCo EGL offscreen rendering; libosmesa6: OSMesa
# fallback; ffmpeg: the shared libraries torchcodec loads to decode LeRobot videos.
debs=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libosmesa6 ffmpeg)
missing=()
if command -v dpkg >/dev/null 2>&1; then
  for p in "${debs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
fi
if ((${#missing[@]})); then
  if [[ $(id -u) == 0 ]] && command -v apt-get >/dev/null 2>&1; then
    say "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  else
    say "missing Debian packages (install them as root): apt-get install ${missing[*]}"
    say "continuing; rendering, open3d or video decoding may fail until they are installed"
  fi
fi

# --- Python >= 3.12 -----------------------------------------------------------------------
is_ok_python() { "$1" -c 'import sys, venv; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }
find_python() {
  local c
  if [[ -n "${SRVT_PYTHON:-}" ]]; then
    is_ok_python "$SRVT_PYTHON" && { echo "$SRVT_PYTHON"; return; }
    say "SRVT_PYTHON=$SRVT_PYTHON is not a Python >= 3.12"; return 1
  fi
  # Prefer 3.12 (what lerobot 0.6.1 was measured on), then newer ones, on PATH first.
  for c in python3.12 python3.13 python3.14 python3; do
    if command -v "$c" >/dev/null 2>&1 && is_ok_python "$(command -v "$c")"; then command -v "$c"; return; fi
  done
  if command -v pyenv >/dev/null 2>&1; then
    for c in "$(pyenv root)"/versions/3.12*/bin/python "$(pyenv root)"/versions/3.1[3-9]*/bin/python; do
      [[ -x "$c" ]] && is_ok_python "$c" && { echo "$c"; return; }
    done
  fi
  return 1
}

want="$(cat "$root/pyproject.toml" "$root/scripts/setup.sh" | sha256sum | cut -d' ' -f1)"
if [[ -x "$venv/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
  exit 0
fi

py="$(find_python)" || { say "no Python >= 3.12 found on PATH or in pyenv; install one or set SRVT_PYTHON"; exit 1; }
if [[ ! -x "$venv/bin/python" ]] || ! is_ok_python "$venv/bin/python"; then
  say "creating $venv with $py ($("$py" --version))"
  rm -rf "$venv"
  "$py" -m venv "$venv"
fi
say "installing the project and its test extras into .venv (first time: a few minutes, ~3 GB)"
log="$venv/setup-pip.log"
if ! { "$venv/bin/python" -m pip install --upgrade pip && "$venv/bin/python" -m pip install -e "$root[test]"; } >"$log" 2>&1; then
  tail -n 30 "$log" >&2
  say "pip install failed; full log: $log"
  exit 1
fi
echo "$want" >"$stamp"
say "done: $venv"
