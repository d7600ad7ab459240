#!/usr/bin/env bash
# The shared body of deploy/vision-pc.sh and deploy/control-pc.sh: one lab host's Zenoh
# router and services (`ballcatch up --role ROLE`), the router's endpoints from a JSON5 file
# (BALLCATCH_ROUTER_CONFIG overrides it), and, when secrets/<role>/ exists (made by
# `python -m ballcatch.security`; BALLCATCH_SECURE names another folder, empty turns it off),
# authentication for every session and access control on the router.
# Usage: deploy/lab-host.sh ROLE ROUTER_CONFIG [ballcatch up flags ...]
set -euo pipefail
cd "$(dirname "$0")/.."
role=$1
router_config=$2
shift 2
bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
args=(--role "$role" --router-config "${BALLCATCH_ROUTER_CONFIG:-$router_config}")
secure=${BALLCATCH_SECURE-secrets}
if [ -n "$secure" ] && [ -d "$secure/$role" ]; then
  args+=(--secure "$secure")
else
  # `ballcatch up` refuses a lab role open to the lab network unless told so
  echo "deploy ($role): no ${secure:-credentials folder}/$role/: running WITHOUT authentication" >&2
  args+=(--insecure)
fi
exec .venv/bin/ballcatch up "${args[@]}" "$@"
