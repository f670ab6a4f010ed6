"""`ArmInterface` on the PyBullet world: position control at every physics step."""

import numpy as np

from ocm_core.backend import CancelFlag
from ocm_sim.world import World
from ocm_skills.arm_interface import ArmInterface, ExecutionResult, ExecutionStatus
from ocm_skills.trajectory import JointTrajectory


class SimArm(ArmInterface):
    """The simulated UR5 + suction cup; stepping physics is how robot time passes."""

    def __init__(self, world: World, *, settle_tolerance: float = 2e-3,
                 settle_velocity: float = 0.02, settle_timeout: float = 0.5,
                 position_gain: float = 0.3):
        self.world = world
        self.settle_tolerance = float(settle_tolerance)
        self.settle_velocity = float(settle_velocity)
        self.settle_timeout = float(settle_timeout)
        self.position_gain = float(position_gain)
        self.step_hooks = []  # callables(world) run after every physics step (tests, faults)

    def now(self) -> float:
        """Simulated time (s) since the last reset."""
        return self.world.sim_time

    def joint_positions(self) -> np.ndarray:
        """Measured joint angles."""
        return self.world.joint_positions()

    def tcp_pose(self):
        """Ground-truth TCP pose (position, quaternion wxyz)."""
        return self.world.tcp_pose()

    def _step(self) -> None:
        self.world.step(1)
        for hook in self.step_hooks:
            hook(self.world)

    def execute_trajectory(self, trajectory: JointTrajectory, *, deadline=None,
                           cancel: CancelFlag | None = None) -> ExecutionResult:
        """Stream the trajectory to the motors one physics step at a time, then settle."""
        w = self.world
        t0 = w.sim_time
        dt = w.time_step
        n = int(np.ceil(trajectory.duration / dt))
        q_final = trajectory.final
        for i in range(1, n + 1):
            if cancel is not None and cancel.is_set:
                self._hold()
                return ExecutionResult(ExecutionStatus.CANCELED, w.sim_time - t0)
            if deadline is not None and w.sim_time >= deadline:
                self._hold()
                return ExecutionResult(ExecutionStatus.TIMEOUT, w.sim_time - t0)
            q, qd = trajectory.sample(i * dt)
            w.set_joint_targets(q, qd, self.position_gain)
            self._step()
        w.set_joint_targets(q_final, None, self.position_gain)
        t_settle = w.sim_time
        while True:
            err = float(np.max(np.abs(w.joint_positions() - q_final)))
            vel = float(np.max(np.abs(w.joint_velocities())))
            if err <= self.settle_tolerance and vel <= self.settle_velocity:
                return ExecutionResult(ExecutionStatus.DONE, w.sim_time - t0, err)
            if deadline is not None and w.sim_time >= deadline:
                return ExecutionResult(ExecutionStatus.TIMEOUT, w.sim_time - t0, err)
            if w.sim_time - t_settle > self.settle_timeout:
                return ExecutionResult(ExecutionStatus.TRACKING_ERROR, w.sim_time - t0, err)
            self._step()

    def _hold(self) -> None:
        # Stop where we are (a real controller would decelerate; one step is enough here).
        self.world.set_joint_targets(self.world.joint_positions(), None, self.position_gain)

    def set_gripper(self, on: bool) -> None:
        """Vacuum valve."""
        self.world.gripper.set_vacuum(on)

    def gripper_on(self) -> bool:
        """Commanded vacuum."""
        return self.world.gripper.vacuum

    def grasp_detected(self) -> bool:
        """Vacuum switch: something seals the cup."""
        return self.world.gripper.held_body is not None

    def wait(self, seconds: float) -> None:
        """Step physics for `seconds`, holding the current joint targets."""
        for _ in range(int(round(seconds / self.world.time_step))):
            self._step()
