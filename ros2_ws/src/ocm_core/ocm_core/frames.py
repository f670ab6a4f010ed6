"""Frames of the cell and rigid transforms between them (numpy only).

- ``BASE_FRAME`` (``base_link``): the UR5 base; every `Scene` is in it.
- ``CAMERA_FRAME`` (``kinect2_rgb_optical_frame``): the Kinect2 colour camera's optical
  frame (ROS convention REP 103/105: z along the optical axis, x right, y down in the
  image). The sim node reports object poses in it, as the paper's Kinect2 does; the
  perception node maps them to the base frame with a calibration (a parameter).

A pose is ``(position (3,), quaternion (4,) w, x, y, z)``; ``a_from_b`` (4x4) maps
coordinates in frame b to frame a: it is the pose of b in a.
"""
from __future__ import annotations

import numpy as np

from ocm_core.transforms import quat_to_matrix_wxyz

BASE_FRAME = 'base_link'
CAMERA_FRAME = 'kinect2_rgb_optical_frame'

#: Where the simulated Kinect2 hangs: 1 m above the table centre line, looking straight
#: down, image "up" along the base +x axis (``ocm_sim.camera.overhead_kinect``).
KINECT_POSITION_IN_BASE = (0.6, 0.0, 1.0)
#: Its optical frame in the base frame: x_cam = -y_base, y_cam = -x_base, z_cam = -z_base.
KINECT_ROTATION_IN_BASE = np.array([[0.0, -1.0, 0.0],
                                    [-1.0, 0.0, 0.0],
                                    [0.0, 0.0, -1.0]])


def matrix_to_quat_wxyz(rotation) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a 3x3 rotation matrix (Shepperd's method)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.asarray(q) / np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def pose_matrix(position, quaternion_wxyz) -> np.ndarray:
    """4x4 homogeneous matrix of a pose."""
    out = np.eye(4)
    out[:3, :3] = quat_to_matrix_wxyz(quaternion_wxyz)
    out[:3, 3] = np.asarray(position, dtype=float)
    return out


def matrix_pose(matrix) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion (4,) w, x, y, z) of a 4x4 homogeneous matrix."""
    matrix = np.asarray(matrix, dtype=float)
    return matrix[:3, 3].copy(), matrix_to_quat_wxyz(matrix[:3, :3])


def invert(matrix) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    matrix = np.asarray(matrix, dtype=float)
    out = np.eye(4)
    out[:3, :3] = matrix[:3, :3].T
    out[:3, 3] = -matrix[:3, :3].T @ matrix[:3, 3]
    return out


def transform_poses(a_from_b, positions, quaternions_wxyz) -> tuple[np.ndarray, np.ndarray]:
    """Poses in frame b -> frame a. positions (N, 3), quaternions (N, 4) -> same shapes."""
    t = np.asarray(a_from_b, dtype=float)
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    quats = np.asarray(quaternions_wxyz, dtype=float).reshape(-1, 4)
    out_p = positions @ t[:3, :3].T + t[:3, 3]
    out_q = np.array([matrix_to_quat_wxyz(t[:3, :3] @ quat_to_matrix_wxyz(q)) for q in quats])
    return out_p, out_q.reshape(-1, 4)


def kinect_in_base() -> np.ndarray:
    """base_from_camera (4x4) of the simulated Kinect2: the default calibration."""
    out = np.eye(4)
    out[:3, :3] = KINECT_ROTATION_IN_BASE
    out[:3, 3] = KINECT_POSITION_IN_BASE
    return out
