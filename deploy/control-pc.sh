#!/usr/bin/env bash
# Control PC: its Zenoh router and the estimator, controller, robot bridge and (role
# control-pc) the simulator (thin wrapper over `ballcatch up --role control-pc`).
# Installs what is missing first, like deploy/local.sh. BALLCATCH_ROLE=control-pc-nosim
# leaves the simulator to a third host (`ballcatch up --role sim-host`, docs/two_pcs.md).
# The router's endpoints come from deploy/control-pc.json5 (edit the lab addresses there,
# or point BALLCATCH_ROUTER_CONFIG at your own file). When secrets/<role>/ exists (made by
# `python -m services.security`; BALLCATCH_SECURE names another folder, empty turns it
# off), every session authenticates and the router enforces access control.
# Examples:
#   deploy/control-pc.sh --throws 5     # wait for the vision PC, inject 5 throws, stop
#   deploy/control-pc.sh                # run until Ctrl-C
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
role=${BALLCATCH_ROLE:-control-pc}
args=(--role "$role" --router-config "${BALLCATCH_ROUTER_CONFIG:-deploy/control-pc.json5}")
secure=${BALLCATCH_SECURE-secrets}
if [ -n "$secure" ]; then
  if [ -d "$secure/$role" ]; then
    args+=(--secure "$secure")
  else
    echo "control-pc.sh: no $secure/$role/: running WITHOUT authentication" >&2
  fi
fi
exec .venv/bin/ballcatch up "${args[@]}" "$@"
