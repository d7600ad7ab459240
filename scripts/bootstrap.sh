#!/usr/bin/env bash
# Make this checkout runnable on a fresh machine: the system libraries MuJoCo's offscreen
# rendering needs (EGL/Mesa), Chromium (the web viewer's browser test), a virtual
# environment in .venv with the exact locked versions, and the project itself. Safe to run
# again: it does only what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
for lib in libEGL.so.1 libGL.so.1 libOpenGL.so.0; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || need_apt+=("$lib")
done
if ! ls /usr/lib/*/dri/swrast_dri.so /usr/lib/*/dri/*_dri.so >/dev/null 2>&1 \
   && ! ls /usr/lib/*/libgallium* >/dev/null 2>&1; then
  need_apt+=(mesa-dri)
fi
command -v ip >/dev/null 2>&1 || need_apt+=(iproute2)  # the two-host network test
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)  # the web viewer's browser test
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "bootstrap: installing system packages (${need_apt[*]})"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq \
    libegl1 libgl1 libopengl0 libegl-mesa0 libgl1-mesa-dri libglx-mesa0 iproute2 chromium >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv"
  "$PY" -m venv .venv
fi
stamp=.venv/.ballcatch-lock
if [ ! -f "$stamp" ] || ! cmp -s requirements.lock "$stamp"; then
  echo "bootstrap: installing locked dependencies"
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q -r requirements.lock
  .venv/bin/python -m pip install -q --no-deps -e .
  cp requirements.lock "$stamp"
fi
# optional extras: BALLCATCH_EXTRAS=cluster adds Ray (ballcatch campaign --ray)
if [[ " ${BALLCATCH_EXTRAS:-} " == *" cluster "* ]]; then
  cstamp=.venv/.ballcatch-cluster-lock
  if [ ! -f "$cstamp" ] || ! cmp -s requirements-cluster.lock "$cstamp"; then
    echo "bootstrap: installing the cluster extra (Ray)"
    .venv/bin/python -m pip install -q -r requirements-cluster.lock
    cp requirements-cluster.lock "$cstamp"
  fi
fi
# the estimator's and the controller's compiled loops (Numba): compiled into __pycache__ once
# per machine (seconds), so no service compiles them at its start; milliseconds when cached
PYTHONPATH="$PWD" .venv/bin/python -c "from services.rk4_jit import warm_up; warm_up()
from controller_service.servo_jit import warm_up as servo; servo()
from controller_service.ibvs_jit import warm_up as laws; laws()"
