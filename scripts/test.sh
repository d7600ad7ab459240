#!/usr/bin/env bash
# The test command of the README (and of CI): bootstrap, lint, type-check, tests.
set -euo pipefail
cd "$(dirname "$0")/.."
BALLCATCH_EXTRAS="${BALLCATCH_EXTRAS:-} cluster" bash scripts/bootstrap.sh  # Ray: its test
export MUJOCO_GL=egl PYTHONPATH="$PWD"
echo "== ruff"; .venv/bin/ruff check .
echo "== mypy"; .venv/bin/mypy schemas services vision_service estimator_service controller_service robot_bridge sim_service ballcatch scripts
if [ $# -gt 0 ]; then  # pytest options given (-m unit, -p random_order --random-order, ...)
  echo "== pytest $*"; exec .venv/bin/python -m pytest tests "$@"  # (realtime tests last)
fi
# everything but the realtime tests, two files at a time (pytest-xdist, one file per worker:
# a module's fixtures are made once); then the realtime tests alone on the machine, whose
# deadlines (an acknowledgement timeout, a C4G's 2 ms cycle, a link cut) must meet no load of
# this suite's own
echo "== pytest (all but realtime, ${BALLCATCH_TEST_WORKERS:-2} workers)"
rc=0
.venv/bin/python -m pytest tests -n "${BALLCATCH_TEST_WORKERS:-2}" --dist loadfile \
  -m "not realtime" || rc=$?
echo "== pytest (realtime)"
.venv/bin/python -m pytest tests -m realtime || rc=$((rc > 0 ? rc : $?))
exit "$rc"
