#!/usr/bin/env bash
# The test suite: set-up (idempotent), then pytest. Extra arguments go to pytest.
# Runs on one worker process per core (pytest-xdist, at most 4; SRVT_TEST_WORKERS=0 runs in this
# process), a test file per worker so that module fixtures are built once; tests/conftest.py splits
# the torch/OpenMP threads between the workers.
set -uo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup.sh" || exit 1
cd "$root"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
workers="${SRVT_TEST_WORKERS:-$(nproc 2>/dev/null || echo 1)}"
(( workers > 4 )) && workers=4
.venv/bin/python -m pytest -q -p no:cacheprovider --timeout=900 --durations=15 -n "$workers" --dist loadfile "$@"
rc=$?
if [[ $rc == 5 ]]; then echo "no tests were collected" >&2; exit 1; fi
exit $rc
