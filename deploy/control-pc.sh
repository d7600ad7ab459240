#!/usr/bin/env bash
# Control PC: its Zenoh router and the estimator, controller, robot bridge and (role
# control-pc) the simulator (thin wrapper over `ballcatch up --role control-pc`).
# Installs what is missing first, like deploy/local.sh. BALLCATCH_ROLE=control-pc-nosim
# leaves the simulator to a third host (`ballcatch up --role sim-host`, docs/two_pcs.md).
# The router's endpoints come from deploy/control-pc.json5 (edit the lab addresses there,
# or point BALLCATCH_ROUTER_CONFIG at your own file). When secrets/<role>/ exists (made by
# `python -m ballcatch.security`; BALLCATCH_SECURE names another folder, empty turns it
# off), every session authenticates and the router enforces access control.
#
# The real robot: BALLCATCH_C4G=<bridge JSON5> (deploy/bridge-c4g.json5: the C4G link's
# address, port and bounds) runs role control-pc-nosim with --clock wall --backend c4g-robot
# --service-config bridge=<that file>: the bridge talks C4G Open to the C4G in real time,
# no simulator, no camera on this PC (docs/two_pcs.md, "The real robot").
# Examples:
#   deploy/control-pc.sh --throws 5     # wait for the vision PC, inject 5 throws, stop
#   deploy/control-pc.sh                # run until Ctrl-C
#   BALLCATCH_C4G=deploy/bridge-c4g.json5 deploy/control-pc.sh    # the real robot
# The body is deploy/lab-host.sh, shared with deploy/vision-pc.sh.
set -euo pipefail
if [ -n "${BALLCATCH_C4G:-}" ]; then
  exec bash "$(dirname "$0")/lab-host.sh" control-pc-nosim deploy/control-pc.json5 \
    --clock wall --backend c4g-robot --service-config "bridge=$BALLCATCH_C4G" "$@"
fi
exec bash "$(dirname "$0")/lab-host.sh" "${BALLCATCH_ROLE:-control-pc}" deploy/control-pc.json5 "$@"
