#!/usr/bin/env bash
# Run the test suite with the project's venv: bash scripts/run_tests.sh [pytest args...]
# Isolates ROS 2 traffic: a per-run ROS_DOMAIN_ID (from the process id) unless one is
# set, and discovery restricted to localhost. "No tests collected" (exit 5) is a failure.
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
VPY="$REPO/.venv/bin/python"
[[ -x "$VPY" ]] || { echo "[tests] no venv at $REPO/.venv: run 'bash scripts/setup.sh' first" >&2; exit 1; }

# Domain ids 1..101 (0 is everybody's default; > 101 risks port clashes on Linux).
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $$ % 101 + 1 ))}"
# Jazzy: ROS_AUTOMATIC_DISCOVERY_RANGE replaces ROS_LOCALHOST_ONLY. Setting the old
# variable as well makes rcl print two deprecation warnings per node, so it is not set.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export CM_BNB_NUMBA_CACHE_DIR="${CM_BNB_NUMBA_CACHE_DIR:-$REPO/.cache/numba}"
mkdir -p "$CM_BNB_NUMBA_CACHE_DIR"

echo "[tests] ROS_DOMAIN_ID=$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE CM_BNB_NUMBA_CACHE_DIR=$CM_BNB_NUMBA_CACHE_DIR"
rc=0
# --durations: the slowest tests at the end of every run (what keeps CI near its 20 min).
# No path here: pytest.ini's testpaths (test/) applies when none is given, and a path given
# (bash scripts/run_tests.sh test/node) runs just that.
"$VPY" -m pytest -q --durations=25 "$@" || rc=$?
if [[ $rc -eq 5 ]]; then
    echo "[tests] ERROR: pytest collected no tests (exit 5); treated as a failure" >&2
fi
exit "$rc"
