"""Work-cell constants: the single source of truth for geometry shared by all packages.

World frame = UR5 base frame (``base_link``): metres, right-handed, z up, the robot base
stands at the origin on the table and "in front of the robot" is +x. Quaternions are
(w, x, y, z). Nothing here imports ROS, PyBullet or torch.
"""

import math

#: Height of the table top plane (m). Objects resting on the table have bottom z = TABLE_Z.
TABLE_Z = 0.0

#: Table top extent in x and y (m), ``(min, max)``. The base (origin) stands on it, the
#: placement regions of the tasks lie in front of it (+x).
TABLE_X = (-0.30, 0.90)
TABLE_Y = (-0.60, 0.60)

#: Safety distance (m) of pick/place ``pose1`` above the top face of an object, and hover
#: height of ``move``: the EE goes to z = top(object) + HOVER_HEIGHT.
HOVER_HEIGHT = 0.10

#: EE (suction-cup tip) position of ``arm_init`` (m). Off to the side and high, so that the
#: arm is out of the camera's view of the table centre and clear of any stack.
HOME_EE_POSITION = (0.25, -0.25, 0.45)

#: EE working orientation, (w, x, y, z): 180 deg about x, tool z axis pointing down.
EE_DOWN_QUATERNION = (0.0, 1.0, 0.0, 0.0)

#: Identity orientation (w, x, y, z) of objects standing upright.
IDENTITY_QUATERNION = (1.0, 0.0, 0.0, 0.0)

#: Axis-aligned workspace box ``((x_min, x_max), (y_min, y_max), (z_min, z_max))`` (m).
#: An object whose centre leaves it (fell off the table, thrown away) ends the episode.
#: xy = the table top; z from slightly below the table (an object that fell off) to well
#: above the highest reachable stack.
WORKSPACE_BOUNDS = ((TABLE_X[0], TABLE_X[1]), (TABLE_Y[0], TABLE_Y[1]), (TABLE_Z - 0.02, 1.0))

#: Horizontal reach (m) of the EE from the base z axis for top-down work: inside
#: REACH_RADIUS_MIN the arm collides with itself, beyond REACH_RADIUS_MAX the UR5 (0.85 m
#: arm reach) cannot keep the tool pointing down near the table.
REACH_RADIUS_MIN = 0.25
REACH_RADIUS_MAX = 0.75

#: Highest EE z (m) accepted as reachable with the tool pointing down.
REACH_Z_MAX = 0.60


def in_workspace(position) -> bool:
    """Whether a position ``(3,)`` lies inside WORKSPACE_BOUNDS (bounds included)."""
    return all(lo <= float(p) <= hi for p, (lo, hi) in zip(position, WORKSPACE_BOUNDS))


def reachable(position) -> bool:
    """Whether an EE position ``(3,)`` is reachable top-down (radius and height limits)."""
    radius = math.hypot(float(position[0]), float(position[1]))
    return (REACH_RADIUS_MIN <= radius <= REACH_RADIUS_MAX
            and TABLE_Z <= float(position[2]) <= REACH_Z_MAX)
