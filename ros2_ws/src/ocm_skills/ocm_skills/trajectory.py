"""Joint-space trajectories with velocity and acceleration limits.

A path is a polyline of joint configurations (two points for a joint move, IK samples of a
straight TCP line for approach/retreat). It is timed by one trapezoidal profile on the
normalised arc parameter, scaled so that no joint exceeds its velocity or acceleration
limit and the TCP does not exceed an optional Cartesian speed. The result is a list of
time-stamped points (positions, velocities), as a `trajectory_msgs/JointTrajectory`
would carry to a real driver.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class JointTrajectory:
    """Time-stamped joint points; `times[0] == 0`."""

    times: np.ndarray  # (K,)
    positions: np.ndarray  # (K, 6)
    velocities: np.ndarray  # (K, 6)

    @property
    def duration(self) -> float:
        """Time of the last point (s)."""
        return float(self.times[-1])

    @property
    def final(self) -> np.ndarray:
        """Last configuration."""
        return self.positions[-1]

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity at time `t` (linear interpolation, clamped at the ends)."""
        if t <= 0.0:
            return self.positions[0].copy(), self.velocities[0].copy()
        if t >= self.times[-1]:
            return self.positions[-1].copy(), np.zeros(self.positions.shape[1])
        k = int(np.searchsorted(self.times, t, side='right')) - 1
        a = (t - self.times[k]) / (self.times[k + 1] - self.times[k])
        q = (1 - a) * self.positions[k] + a * self.positions[k + 1]
        qd = (1 - a) * self.velocities[k] + a * self.velocities[k + 1]
        return q, qd


def _trapezoid(v_max: float, a_max: float, length: float = 1.0):
    """Time of a rest-to-rest trapezoidal (or triangular) profile over `length`."""
    if length <= 0:
        return 0.0, 0.0, v_max
    t_acc = v_max / a_max
    if a_max * t_acc ** 2 >= length:  # triangular: never reaches v_max
        t_acc = np.sqrt(length / a_max)
        return 2 * t_acc, t_acc, a_max * t_acc
    t_flat = (length - a_max * t_acc ** 2) / v_max
    return 2 * t_acc + t_flat, t_acc, v_max


def time_path(waypoints, joint_velocity_limits, joint_acceleration_limits,
              tcp_points=None, max_tcp_speed: float | None = None,
              dt: float = 0.02) -> JointTrajectory:
    """Time a joint polyline with one trapezoidal profile on its normalised arc length.

    `tcp_points` (same length as `waypoints`) and `max_tcp_speed` add a Cartesian speed
    limit along the polyline (straight approach/retreat lines).
    """
    wp = np.atleast_2d(np.asarray(waypoints, dtype=float))
    if len(wp) == 1:
        wp = np.vstack([wp, wp])
    vlim = np.asarray(joint_velocity_limits, dtype=float)
    alim = np.asarray(joint_acceleration_limits, dtype=float)
    seg = np.diff(wp, axis=0)
    # Arc parameter s in [0, 1], proportional to the joint-space (inf-norm scaled) length.
    seg_len = np.max(np.abs(seg) / vlim, axis=1)
    total = float(seg_len.sum())
    if total < 1e-9:
        return JointTrajectory(np.array([0.0]), wp[:1].copy(), np.zeros((1, wp.shape[1])))
    s_knots = np.concatenate([[0.0], np.cumsum(seg_len) / total])
    ds = np.diff(s_knots)
    ds[ds < 1e-12] = 1e-12
    dq_ds = np.abs(seg) / ds[:, None]  # joint rate per unit s on each segment
    v_s = float(np.min(vlim / np.maximum(dq_ds.max(axis=0), 1e-12)))
    a_s = float(np.min(alim / np.maximum(dq_ds.max(axis=0), 1e-12)))
    if tcp_points is not None and max_tcp_speed:
        tcp = np.asarray(tcp_points, dtype=float)
        dx_ds = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / ds
        v_s = min(v_s, max_tcp_speed / max(float(dx_ds.max()), 1e-12))
    duration, t_acc, v_peak = _trapezoid(v_s, a_s)
    n = max(2, int(np.ceil(duration / dt)) + 1)
    times = np.linspace(0.0, duration, n)
    s = np.empty(n)
    sd = np.empty(n)
    a = v_peak / t_acc if t_acc > 0 else 0.0
    for i, t in enumerate(times):
        if t < t_acc:
            s[i], sd[i] = 0.5 * a * t * t, a * t
        elif t > duration - t_acc:
            r = duration - t
            s[i], sd[i] = 1.0 - 0.5 * a * r * r, a * r
        else:
            s[i], sd[i] = 0.5 * a * t_acc ** 2 + v_peak * (t - t_acc), v_peak
    s = np.clip(s, 0.0, 1.0)
    s[-1], sd[-1], sd[0] = 1.0, 0.0, 0.0
    k = np.clip(np.searchsorted(s_knots, s, side='right') - 1, 0, len(seg) - 1)
    frac = (s - s_knots[k]) / ds[k]
    positions = wp[k] + frac[:, None] * seg[k]
    velocities = (seg[k] / ds[k][:, None]) * sd[:, None]
    return JointTrajectory(times, positions, velocities)
