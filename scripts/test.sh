#!/usr/bin/env bash
# Set up, then run the default test suite (slow and GPU tests deselected), one worker per core.
# Extra arguments go to pytest. pytest's "no tests ran" (exit 5) is a failure.
set -uo pipefail
cd "$(dirname "$0")/.."
LATENTNN_EXTRAS=sim,dev,ray bash scripts/setup.sh || exit 1
export MUJOCO_GL=${MUJOCO_GL:-egl}
# one pytest worker per core (at most 4; each test keeps one torch thread, tests/conftest.py),
# slow tests handed to whichever worker is free (worksteal); LATENTNN_TEST_WORKERS=0 runs in
# this process alone
.venv/bin/python -m pytest -q --durations=15 -n "${LATENTNN_TEST_WORKERS:-auto}" --maxprocesses 4 \
  --dist worksteal "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "test: pytest collected no tests; failing" >&2
  exit 1
fi
exit $rc
