#!/usr/bin/env bash
# The test suite, as CI runs it: set up (idempotent), start PostgreSQL if it is down, run pytest.
# Arguments go to pytest; the edit-test loop leaves out what starts Ray, a study in a subprocess, a
# browser or a long run (tests/conftest.py marks them): bash scripts/test.sh -m "not integration"
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if command -v pg_isready >/dev/null && ! pg_isready -q -h 127.0.0.1 -p 5432; then
  echo "[test] starting PostgreSQL"
  pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql | head -1)" main start || true
fi
if ! command -v pg_isready >/dev/null || ! pg_isready -q -h 127.0.0.1 -p 5432; then
  echo "[test] error: no PostgreSQL answers on 127.0.0.1:5432 (not installed, or the port is taken by" \
       "another program): the tests marked postgres will fail; -m 'not postgres' leaves them out" >&2
fi
# The HTML report test renders pages in headless Chromium (Debian's package).
if ! command -v chromium >/dev/null; then
  echo "[test] installing chromium for the HTML report test"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null \
    || echo "[test] could not install chromium; the HTML browser test will be skipped" >&2
fi
export MUJOCO_GL=${MUJOCO_GL:-egl} RAY_USAGE_STATS_ENABLED=0
# In parallel (pytest-xdist): most of the suite's time is spent waiting on processes it starts
# (schedulers, Ray workers, leases running out), so 3 workers on 2 cores halve it. Tests that share
# an expensive module fixture name an xdist_group and stay on one worker. VARSTUDY_TEST_WORKERS=0
# (or any -n / -p no:xdist of yours) runs it in one process.
workers=${VARSTUDY_TEST_WORKERS:-3}
parallel=(-n "$workers" --dist loadgroup)
for arg in "$@"; do
  case "$arg" in -n|-n*|--numprocesses*|no:xdist) parallel=() ;; esac
done
[ "$workers" = "0" ] && parallel=()
exec .venv/bin/python -m pytest "${parallel[@]}" "$@"
