"""Quaternion helpers at the PyBullet boundary: our code is (w, x, y, z), PyBullet (x, y, z, w)."""

import numpy as np


def wxyz_to_xyzw(q) -> list[float]:
    """(w, x, y, z) -> (x, y, z, w)."""
    w, x, y, z = (float(v) for v in q)
    return [x, y, z, w]


def xyzw_to_wxyz(q) -> np.ndarray:
    """(x, y, z, w) -> (w, x, y, z)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([w, x, y, z])


def quat_to_matrix_wxyz(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_angle_wxyz(a, b) -> float:
    """Angle (rad) of the rotation between two unit quaternions (w, x, y, z)."""
    d = abs(float(np.dot(np.asarray(a, float), np.asarray(b, float))))
    d /= float(np.linalg.norm(a) * np.linalg.norm(b))
    return 2.0 * float(np.arccos(min(1.0, d)))
