#!/usr/bin/env bash
# Make the ROS 2 Jazzy command line (`ros2 run`, `ros2 launch`, `ros2 topic`, `ros2 param`,
# `ros2 node`, `ros2 pkg`) work in the venv where no ROS 2 install provides it.
#
# ros2cli and launch are not on PyPI. The project's shared folder vendors them as
# upstream source (../shared/vendor/ros2-jazzy, Apache-2.0, commits in its README): this
# script pip-installs them from there (each package copied to a temporary folder first:
# pip builds inside the source folder and shared/ is read-only), their own dependencies
# from PyPI, and builds composition_interfaces (imported by launch_ros) with rosidl, the
# same way scripts/build_msgs.sh builds the event messages. Nothing is copied into the
# repository.
#
# Where a ROS 2 Jazzy install already provides `ros2` and launch_ros (e.g. /opt/ros/jazzy
# sourced), nothing is installed. Without the vendored folder it says so and exits 0:
# everything else of the project works without the ros2 command.
#
# Called by scripts/setup.sh with VENV set; runnable on its own:
#     VENV=/path/to/venv bash scripts/install_ros2_tools.sh
# Idempotent: a stamp of the vendored sources is kept in <venv>/share/cm_bnb_ros_ros2cli.
#
# Environment:
#   VENV                     the venv (default <repo>/.venv)
#   CM_BNB_ROS2_VENDOR       the vendored sources (default <repo>/../shared/vendor/ros2-jazzy)
#   CM_BNB_SKIP_ROS2_TOOLS=1 do nothing
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-$REPO/.venv}"
VPY="$VENV/bin/python"
VENDOR="${CM_BNB_ROS2_VENDOR:-$REPO/../shared/vendor/ros2-jazzy}"
STAMP_DIR="$VENV/share/cm_bnb_ros_ros2cli"
export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_ROOT_USER_ACTION=ignore

log() { printf '[ros2] %s\n' "$*"; }
die() { printf '[ros2] ERROR: %s\n' "$*" >&2; exit 1; }

[[ "${CM_BNB_SKIP_ROS2_TOOLS:-0}" == 1 ]] && { log "CM_BNB_SKIP_ROS2_TOOLS=1: skipped"; exit 0; }
[[ -x "$VPY" ]] || die "no venv python at $VPY (run scripts/setup.sh, or set VENV)"

# Python packages, in install order (folder names under $VENDOR).
PY_PKGS=(launch launch_yaml launch_xml rosidl_runtime_py_src ros2cli ros2pkg ros2run ros2node
         ros2topic ros2param launch_ros ros2launch)
# Their third-party and ROS dependencies that are on PyPI.
PY_DEPS=(ros-jazzy-lifecycle-msgs osrf-pycommon lark pyyaml packaging psutil
         importlib-metadata argcomplete)

# --- 1. a ROS 2 install that already has the tools ---------------------------------------
if [[ ! -f "$STAMP_DIR/stamp" ]] && command -v ros2 >/dev/null 2>&1 \
        && [[ "$(command -v ros2)" != "$VENV/bin/ros2" ]] \
        && "$VPY" -c 'import launch_ros, ros2cli' >/dev/null 2>&1; then
    log "ros2 and launch_ros are provided by this environment ($(command -v ros2)); nothing installed"
    exit 0
fi

# --- 2. the vendored sources ------------------------------------------------------------
if [[ ! -d "$VENDOR" ]]; then
    log "NOT INSTALLED: no ROS 2 install provides 'ros2', and the vendored sources"
    log "  ($VENDOR) are absent. 'ros2 run' / 'ros2 launch' will not work in this venv;"
    log "  start the node with $VENV/bin/rotation_estimator instead (README)."
    exit 0
fi
for p in "${PY_PKGS[@]}" composition_interfaces; do
    [[ -d "$VENDOR/$p" ]] || die "the vendored folder $VENDOR lacks $p"
done
want="$( { echo "v1 ${PY_PKGS[*]} ${PY_DEPS[*]}"; \
           cd "$VENDOR" && find "${PY_PKGS[@]}" composition_interfaces -type f \
               \( -name '*.py' -o -name '*.srv' -o -name 'package.xml' -o -name 'setup.cfg' \) \
               -print0 | sort -z | xargs -0 sha256sum; } | sha256sum | cut -d' ' -f1)"
if [[ -f "$STAMP_DIR/stamp" && "$(cat "$STAMP_DIR/stamp")" == "$want" && -x "$VENV/bin/ros2" ]] \
        && "$VPY" -c 'import launch_ros, ros2cli, composition_interfaces.srv' >/dev/null 2>&1; then
    log "up to date ($VENV/bin/ros2)"
    exit 0
fi
t0=$SECONDS

# --- 3. dependencies from PyPI, then the vendored packages ---------------------------------
log "pip: installing their dependencies: ${PY_DEPS[*]}"
"$VPY" -m pip install -q "${PY_DEPS[@]}" || die "pip could not install ${PY_DEPS[*]}"

# launch_ros imports composition_interfaces.srv at import time: build it first.
log "composition_interfaces: building with rosidl (scripts/build_msgs.sh)"
CM_BNB_EXTRA_IFACES="composition_interfaces|$VENDOR/composition_interfaces|rcl_interfaces|2.0.2" \
    VENV="$VENV" CM_BNB_MSGS_BUILD_DIR="$REPO/build/ros2_ifaces" bash "$REPO/scripts/build_msgs.sh" \
    || die "composition_interfaces could not be built"

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
args=()
for p in "${PY_PKGS[@]}"; do
    cp -r "$VENDOR/$p" "$tmp/$p"
    chmod -R u+w "$tmp/$p"
    args+=("$tmp/$p")
done
log "pip: installing ${#PY_PKGS[@]} vendored packages (--no-deps): ${PY_PKGS[*]}"
"$VPY" -m pip install -q --no-deps "${args[@]}" >"$tmp/pip.log" 2>&1 \
    || { tail -n 30 "$tmp/pip.log" >&2; die "pip could not install the vendored packages"; }

# --- 4. check ------------------------------------------------------------------------------
[[ -x "$VENV/bin/ros2" ]] || die "$VENV/bin/ros2 is missing after the install"
"$VPY" -c 'import launch, launch_ros, ros2cli, ros2launch, ros2topic, ros2param, rosidl_runtime_py' \
    || die "the installed tools do not import"
AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" "$VENV/bin/ros2" pkg prefix ros2cli \
    >/dev/null || die "'ros2 pkg prefix ros2cli' fails"
mkdir -p "$STAMP_DIR"
echo "$want" >"$STAMP_DIR/stamp"
log "installed in $((SECONDS - t0)) s: $VENV/bin/ros2 (set AMENT_PREFIX_PATH=$VENV)"
