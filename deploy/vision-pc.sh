#!/usr/bin/env bash
# Vision PC: its Zenoh router and the vision service (thin wrapper over
# `ballcatch up --role vision-pc`). Installs what is missing first, like deploy/local.sh.
# The router's endpoints come from deploy/vision-pc.json5 (edit the lab addresses there,
# or point BALLCATCH_ROUTER_CONFIG at your own file). When secrets/vision-pc/ exists
# (made by `python -m services.security`; BALLCATCH_SECURE names another folder, empty
# turns it off), every session authenticates and the router enforces access control.
# Logs go to runs/<time>/; Ctrl-C stops everything. Steps: docs/two_pcs.md.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
role=vision-pc
args=(--role "$role" --router-config "${BALLCATCH_ROUTER_CONFIG:-deploy/$role.json5}")
secure=${BALLCATCH_SECURE-secrets}
if [ -n "$secure" ]; then
  if [ -d "$secure/$role" ]; then
    args+=(--secure "$secure")
  else
    echo "vision-pc.sh: no $secure/$role/: running WITHOUT authentication" >&2
  fi
fi
exec .venv/bin/ballcatch up "${args[@]}" "$@"
