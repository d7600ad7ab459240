#!/usr/bin/env bash
# Vision PC: its Zenoh router and the vision service (thin wrapper over
# `ballcatch up --role vision-pc`). Installs what is missing first, like deploy/local.sh.
# The router's endpoints come from deploy/vision-pc.json5 (edit the lab addresses there,
# or point BALLCATCH_ROUTER_CONFIG at your own file). When secrets/vision-pc/ exists
# (made by `python -m ballcatch.security`; BALLCATCH_SECURE names another folder, empty
# turns it off), every session authenticates and the router enforces access control.
# Logs go to runs/<time>/; Ctrl-C stops everything. Steps: docs/two_pcs.md.
# The body is deploy/lab-host.sh, shared with deploy/control-pc.sh.
set -euo pipefail
exec bash "$(dirname "$0")/lab-host.sh" vision-pc deploy/vision-pc.json5 "$@"
