#!/usr/bin/env bash
# The main job on a small built-in default: set-up (idempotent), then the pipeline.
# Extra arguments go to scripts/demo.py (see --help).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
exec "$root/.venv/bin/python" "$root/scripts/demo.py" "$@"
