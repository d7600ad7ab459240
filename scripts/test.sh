#!/usr/bin/env bash
# The test command of the README (and of CI): bootstrap, lint, type-check, tests.
set -euo pipefail
cd "$(dirname "$0")/.."
BALLCATCH_EXTRAS="${BALLCATCH_EXTRAS:-} cluster" bash scripts/bootstrap.sh  # Ray: its test
export MUJOCO_GL=egl PYTHONPATH="$PWD"
echo "== ruff"; .venv/bin/ruff check .
echo "== mypy"; .venv/bin/mypy schemas services vision_service estimator_service controller_service robot_bridge sim_service ballcatch scripts
echo "== pytest"; .venv/bin/python -m pytest tests "$@"
