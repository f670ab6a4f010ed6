"""Inverse kinematics for the UR5's suction-cup tip, checked by forward kinematics.

PyBullet's damped-least-squares `calculateInverseKinematics` on a private kinematic copy
of the robot in its own DIRECT client, so solving never disturbs the physics world. Each
solve iterates from the seed (the current joints: the nearest branch) and restarts from
perturbed seeds (first step: the null-space variant with joint limits and the elbow-up
reference as rest pose) when the FK residual stays above tolerance. A solution is
accepted only if FK puts the TCP within `position_tolerance` / `orientation_tolerance` of
the target and no wrist link dips below the table.

(`ur-analytic-ik` is not installed here; the numerical solver meets the tolerances at
~0.1-0.5 ms per call, see docs/simulation.md.)
"""

from dataclasses import dataclass
import time

import numpy as np
import pybullet as pb

from ocm_core.transforms import quat_angle_wxyz, wxyz_to_xyzw, xyzw_to_wxyz
from ocm_sim import ur5_description as ur5


@dataclass
class IKResult:
    """Outcome of one IK query."""

    success: bool
    q: np.ndarray
    position_error: float
    orientation_error: float
    attempts: int
    message: str = ''


class IKSolver:
    """Numerical IK with restarts and an FK residual check (UR5 + suction gripper)."""

    def __init__(self, *, position_tolerance: float = 1e-3,
                 orientation_tolerance: float = np.radians(1.0), restarts: int = 8,
                 iterations: int = 10, max_num_iterations: int = 50,
                 min_link_z: float = 0.005, restart_spread: float = 0.6):
        self.position_tolerance = float(position_tolerance)
        self.orientation_tolerance = float(orientation_tolerance)
        self.restarts = int(restarts)
        self.iterations = int(iterations)
        self.max_num_iterations = int(max_num_iterations)
        self.min_link_z = float(min_link_z)
        self.restart_spread = float(restart_spread)
        self.client = pb.connect(pb.DIRECT)
        self.robot = pb.loadURDF(ur5.urdf_path(), useFixedBase=True,
                                 physicsClientId=self.client)
        self.joints = ur5.arm_joint_indices(self.client, self.robot)
        self.tcp_link = ur5.link_index(self.client, self.robot, ur5.TCP_LINK)
        # Links whose origin must stay above the table: forearm .. tcp.
        self._check_links = [ur5.link_index(self.client, self.robot, n) for n in
                             ('wrist_1_link', 'wrist_2_link', 'wrist_3_link', 'tcp')]
        self.lower = ur5.JOINT_LOWER_LIMITS
        self.upper = ur5.JOINT_UPPER_LIMITS
        self.calls = 0
        self.total_time = 0.0

    def close(self) -> None:
        """Disconnect the private PyBullet client."""
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __del__(self):  # noqa: D105
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _set(self, q) -> None:
        for j, v in zip(self.joints, q):
            pb.resetJointState(self.robot, j, float(v), physicsClientId=self.client)

    def fk(self, q) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose (position, quaternion wxyz) at joint angles `q`."""
        self._set(q)
        st = pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True,
                             physicsClientId=self.client)
        return np.array(st[4]), xyzw_to_wxyz(st[5])

    def _min_link_z(self) -> float:
        return min(pb.getLinkState(self.robot, li, computeForwardKinematics=True,
                                   physicsClientId=self.client)[4][2]
                   for li in self._check_links)

    def _unwrap(self, q, seed) -> np.ndarray:
        """Same joint angles modulo 2 pi, chosen nearest the seed and inside the limits."""
        q = np.asarray(q, dtype=float).copy()
        for i in range(6):
            k = np.round((seed[i] - q[i]) / (2 * np.pi))
            cand = q[i] + 2 * np.pi * k
            if self.lower[i] <= cand <= self.upper[i]:
                q[i] = cand
        return np.clip(q, self.lower, self.upper)

    def _errors(self, q, position, quaternion) -> tuple[float, float]:
        pos, quat = self.fk(q)
        return float(np.linalg.norm(pos - position)), quat_angle_wxyz(quat, quaternion)

    def solve(self, position, quaternion_wxyz, seed=None) -> IKResult:
        """Joint angles putting the TCP at `position` with `quaternion_wxyz`.

        `seed` (default: the elbow-up reference) is the first start and the tie-breaker:
        among accepted solutions the one nearest the seed in joint space wins.
        """
        t0 = time.perf_counter()
        position = np.asarray(position, dtype=float)
        quaternion = np.asarray(quaternion_wxyz, dtype=float)
        seed = ur5.REFERENCE_CONFIGURATION if seed is None else np.asarray(seed, dtype=float)
        rng = np.random.default_rng(0)  # fixed: the same query gives the same answer
        target_q = wxyz_to_xyzw(quaternion)
        best: IKResult | None = None
        attempts = 0
        for attempt in range(self.restarts + 1):
            attempts += 1
            start = seed if attempt == 0 else seed + rng.uniform(
                -self.restart_spread, self.restart_spread, 6) * attempt ** 0.5
            q = np.asarray(start, dtype=float)
            for it in range(self.iterations):
                self._set(q)
                if attempt > 0 and it == 0:
                    # Restarts begin with the null-space variant: limits and the elbow-up
                    # rest pose pull the random start back to the usual branch.
                    sol = pb.calculateInverseKinematics(
                        self.robot, self.tcp_link, position.tolist(), target_q,
                        lowerLimits=self.lower.tolist(), upperLimits=self.upper.tolist(),
                        jointRanges=(self.upper - self.lower).tolist(),
                        restPoses=ur5.REFERENCE_CONFIGURATION.tolist(),
                        maxNumIterations=self.max_num_iterations, residualThreshold=1e-7,
                        physicsClientId=self.client)
                else:
                    # Plain damped least squares converges to ~0.1 mm from a nearby start
                    # (the null-space variant stalls ~2 mm off the target).
                    sol = pb.calculateInverseKinematics(
                        self.robot, self.tcp_link, position.tolist(), target_q,
                        maxNumIterations=self.max_num_iterations, residualThreshold=1e-7,
                        physicsClientId=self.client)
                q = self._unwrap(sol[:6], seed)
                pe, oe = self._errors(q, position, quaternion)
                # Polish to a tenth of the tolerance (one more DLS pass is ~0.05 ms).
                if pe <= 0.1 * self.position_tolerance and \
                        oe <= 0.1 * self.orientation_tolerance:
                    break
            ok = (pe <= self.position_tolerance and oe <= self.orientation_tolerance
                  and self._min_link_z() >= self.min_link_z)
            res = IKResult(ok, q, pe, oe, attempts)
            if ok:
                if best is None or not best.success or (
                        np.linalg.norm(q - seed) < np.linalg.norm(best.q - seed)):
                    best = res
                # A solution close to the seed is the one we want; stop searching.
                if np.max(np.abs(q - seed)) < np.pi / 2 or attempt >= 2:
                    break
            elif best is None or (not best.success and pe < best.position_error):
                best = res
        best.attempts = attempts
        if not best.success:
            best.message = (f'IK failed: residual {best.position_error * 1000:.1f} mm, '
                            f'{np.degrees(best.orientation_error):.1f} deg after '
                            f'{attempts} starts')
        self.calls += 1
        self.total_time += time.perf_counter() - t0
        return best
