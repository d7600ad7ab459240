#!/usr/bin/env bash
# One machine: a Zenoh router and every service as its own process (thin wrapper over
# `ballcatch up`). Installs what is missing first. Logs go to runs/<time>/<service>.log;
# Ctrl-C stops everything. Examples:
#   deploy/local.sh --throws 5 --record runs/demo.rrd   # inject 5 throws, print results
#   deploy/local.sh                                      # run until Ctrl-C; inject with
#                                                        #   .venv/bin/ballcatch throw --seed 3 --connect tcp/127.0.0.1:7447
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
exec .venv/bin/ballcatch up "$@"
