"""`ArmInterface` on the PyBullet world: position control at every physics step."""

import numpy as np

from ocm_core.backend import CancelFlag
from ocm_sim import motion
from ocm_sim.world import World
from ocm_skills.arm_interface import ArmInterface, ExecutionResult, ExecutionStatus
from ocm_skills.trajectory import JointTrajectory

#: How a motion of the sim's controller ended, as the arm interface reports it.
_STATUS = {motion.MotionEnd.DONE: ExecutionStatus.DONE,
           motion.MotionEnd.TIMEOUT: ExecutionStatus.TIMEOUT,
           motion.MotionEnd.CANCELED: ExecutionStatus.CANCELED,
           motion.MotionEnd.TRACKING_ERROR: ExecutionStatus.TRACKING_ERROR,
           motion.MotionEnd.STOPPED: ExecutionStatus.TRACKING_ERROR}


class SimArm(ArmInterface):
    """The simulated UR5 + suction cup; stepping physics is how robot time passes."""

    def __init__(self, world: World, *, settle_tolerance: float = 2e-3,
                 settle_velocity: float = 0.02, settle_timeout: float = 0.5,
                 position_gain: float = 0.3):
        self.world = world
        self.settle = motion.SettleRule(float(settle_tolerance), float(settle_velocity),
                                        float(settle_timeout))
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
        """Stream the trajectory to the motors one physics step at a time, then settle
        (`ocm_sim.motion.follow`, the sim's one joint controller)."""
        def after_step(_elapsed) -> bool:
            for hook in self.step_hooks:
                hook(self.world)
            return False

        result = motion.follow(
            self.world, trajectory.sample, trajectory.duration, trajectory.final,
            gain=self.position_gain, settle=self.settle, cancel=cancel, deadline=deadline,
            after_step=after_step)
        return ExecutionResult(_STATUS[result.end], result.duration, result.error)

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
