"""Where DDS may talk: 127.0.0.1 only, unless the user opens it up on purpose.

The loopback-only setting is the loopback Fast DDS profile (``config/fastdds_localhost.xml``)
with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``. Not ``LOCALHOST``: in Jazzy,
rmw_fastrtps answers ``LOCALHOST`` by adding its own transports on top of the XML profile
(a shared-memory transport, a UDPv4 transport without an interface whitelist and an
any-address metatraffic locator), so every node then also binds 0.0.0.0 and the
machine's other addresses. ``SYSTEM_DEFAULT`` leaves the participant exactly as the
profile defines it (rmw_fastrtps README, "Change participant discovery options"), and the
profile itself keeps discovery on this machine: its only transport is UDPv4 whitelisted
to 127.0.0.1 and its only initial peer is 127.0.0.1. ``ROS_LOCALHOST_ONLY=1`` would
switch the range back to LOCALHOST, and ``ROS_DISCOVERY_SERVER`` would make Fast DDS
call a server elsewhere, so both are removed.

``OCM_DDS=network`` turns all of this off: the environment is then used as given (see
docs/networking.md for a robot network).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, MutableMapping

#: Environment variable that opts out of the loopback-only default.
OPT_OUT_VARIABLE = 'OCM_DDS'
OPT_OUT_VALUE = 'network'

#: Variables that would widen discovery beyond the profile; removed in loopback mode.
WIDENING_VARIABLES = ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER',
                      'ROS_SUPER_CLIENT', 'FASTDDS_ENVIRONMENT_FILE')


def loopback_profile() -> Path:
    """Path of the loopback-only Fast DDS profile (installed share folder, else source)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory('ocm_bringup'), 'config',
                         'fastdds_localhost.xml')
        if installed.is_file():
            return installed.resolve()
    except (ImportError, LookupError, ValueError):
        pass
    return Path(__file__).resolve().parents[1] / 'config' / 'fastdds_localhost.xml'


def loopback_settings(profile: Path | None = None) -> dict[str, str]:
    """The variables that keep a ROS process on 127.0.0.1 (see the module docstring)."""
    path = str(profile or loopback_profile())
    return {
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
        'FASTRTPS_DEFAULT_PROFILES_FILE': path,
        'FASTDDS_DEFAULT_PROFILES_FILE': path,
    }


def opened_up(env: Mapping[str, str]) -> bool:
    """True when the user asked for DDS beyond this machine (``OCM_DDS=network``)."""
    return env.get(OPT_OUT_VARIABLE, '') == OPT_OUT_VALUE


def apply_loopback(env: MutableMapping[str, str], profile: Path | None = None) -> None:
    """Make ``env`` loopback-only in place, unless it opted out with ``OCM_DDS=network``.

    Works on ``os.environ`` too: rcl reads these variables when a context is initialised,
    so calling this before ``rclpy.init`` confines this process as well.
    """
    if opened_up(env):
        return
    for name in WIDENING_VARIABLES:
        env.pop(name, None)
    env.update(loopback_settings(profile))


def loopback_env(env: Mapping[str, str] | None = None,
                 profile: Path | None = None) -> dict[str, str]:
    """A copy of ``env`` (default: this process's) made loopback-only by `apply_loopback`."""
    result = dict(os.environ if env is None else env)
    apply_loopback(result, profile)
    return result
