"""Work-cell constants: the single source of truth for geometry shared by all packages.

World frame = UR5 base frame (``base_link``): metres, right-handed, z up, the robot base
stands at the origin on the table and "in front of the robot" is +x. Quaternions are
(w, x, y, z). Nothing here imports ROS, PyBullet or torch.
"""

import numpy as np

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

#: Beyond this horizontal radius (m) the highest reachable EE z falls: the arm stretches
#: out and cannot also reach up. From REACH_Z_MAX at REACH_FAR_RADIUS it falls linearly
#: to REACH_Z_AT_MAX_RADIUS at REACH_RADIUS_MAX. Measured with the UR5's IK (tool down):
#: the true limit is 0.583 m at r = 0.55, 0.504 m at 0.65 and 0.393 m at 0.75; this line
#: stays 1.2 to 3.6 cm inside it, so whatever the model calls reachable, the arm reaches
#: (tests/sim/test_reach.py checks the line against the IK).
REACH_FAR_RADIUS = 0.50
REACH_Z_AT_MAX_RADIUS = 0.38


def reach_ceiling(radius):
    """Highest reachable EE z (m) at horizontal radius ``radius`` (m); arrays broadcast."""
    radius = np.asarray(radius, dtype=np.float64)
    fall = (REACH_Z_MAX - REACH_Z_AT_MAX_RADIUS) / (REACH_RADIUS_MAX - REACH_FAR_RADIUS)
    return REACH_Z_MAX - fall * np.clip(radius - REACH_FAR_RADIUS, 0.0, None)


def reachable_mask(positions) -> np.ndarray:
    """Whether EE positions ``(..., 3)`` are reachable top-down -> bool ``(...,)``.

    The one reach rule (both environments, the action masks and the skills): horizontal
    radius in [REACH_RADIUS_MIN, REACH_RADIUS_MAX], z in [TABLE_Z, reach_ceiling(r)].
    """
    p = np.asarray(positions, dtype=np.float64)
    radius = np.hypot(p[..., 0], p[..., 1])
    return ((radius >= REACH_RADIUS_MIN) & (radius <= REACH_RADIUS_MAX)
            & (p[..., 2] >= TABLE_Z) & (p[..., 2] <= reach_ceiling(radius)))


def reachable(position) -> bool:
    """Whether one EE position ``(3,)`` is reachable top-down (:func:`reachable_mask`)."""
    return bool(reachable_mask(position))


def table_hover_reachable(xy, heights) -> np.ndarray:
    """Whether objects of ``heights`` (...,) standing on the table at ``xy`` (..., 2) can
    be worked on: their hover pose ``(xy, TABLE_Z + height + HOVER_HEIGHT)`` (what move
    and pick go to, nothing held) is reachable (:func:`reachable_mask`) -> bool (...).
    The reach rule of the task's placement region and of its initial scenes."""
    xy = np.asarray(xy, dtype=np.float64)
    z = TABLE_Z + np.asarray(heights, dtype=np.float64) + HOVER_HEIGHT
    return reachable_mask(np.concatenate([xy, np.broadcast_to(z, xy.shape[:-1])[..., None]],
                                         axis=-1))
