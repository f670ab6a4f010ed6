# Source this file (bash) to use the built workspace: `source scripts/env.sh`.
# It activates .venv, sources the colcon overlay and keeps DDS on this machine.
_ocm_repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$_ocm_repo/.venv/bin/activate"
export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:-$VIRTUAL_ENV}"
# colcon's setup scripts reference unset variables; relax nounset while sourcing them.
case $- in *u*) _ocm_nounset=1; set +u;; *) _ocm_nounset=0;; esac
# shellcheck disable=SC1091
source "$_ocm_repo/ros2_ws/install/setup.bash"
[ "$_ocm_nounset" = 1 ] && set -u
unset _ocm_nounset
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
# DDS only on 127.0.0.1: the loopback Fast DDS profile, applied as it is written. The range
# is SYSTEM_DEFAULT, not LOCALHOST: Jazzy's rmw_fastrtps answers LOCALHOST by adding a
# shared-memory and an unrestricted UDP transport on top of the profile (0.0.0.0 binds).
# ocm_bringup/dds.py does the same for processes started from Python. To reach a robot
# network, export OCM_DDS=network and your own settings first (docs/networking.md).
if [ "${OCM_DDS:-}" != network ]; then
  unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS ROS_DISCOVERY_SERVER ROS_SUPER_CLIENT \
    FASTDDS_ENVIRONMENT_FILE
  export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT
  export FASTRTPS_DEFAULT_PROFILES_FILE="$_ocm_repo/ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml"
  export FASTDDS_DEFAULT_PROFILES_FILE="$FASTRTPS_DEFAULT_PROFILES_FILE"
fi
# Matplotlib without a display; pybullet in DIRECT mode needs none either.
export MPLBACKEND=Agg
unset _ocm_repo
