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
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export FASTRTPS_DEFAULT_PROFILES_FILE="$_ocm_repo/ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml"
export FASTDDS_DEFAULT_PROFILES_FILE="$FASTRTPS_DEFAULT_PROFILES_FILE"
# Matplotlib without a display; pybullet in DIRECT mode needs none either.
export MPLBACKEND=Agg
unset _ocm_repo
