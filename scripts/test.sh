#!/usr/bin/env bash
# The test suite: set-up (idempotent), then pytest. Extra arguments go to pytest.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh" || exit 1
cd "$root"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
.venv/bin/python -m pytest -q -p no:cacheprovider --timeout=900 --durations=15 "$@"
rc=$?
if [[ $rc == 5 ]]; then echo "no tests were collected" >&2; exit 1; fi
exit $rc
