"""The robot-agnostic arm interface the skills talk to.

A skill only ever executes joint trajectories, switches the gripper and reads state
through this ABC. `ocm_skills.sim_arm.SimArm` implements it on the PyBullet world; a real
UR5 driver (ur_robot_driver's joint trajectory controller + an I/O-driven vacuum valve
with a pressure switch) implements the same few methods.
"""

from abc import ABC, abstractmethod
from dataclasses import dataclass
import enum

import numpy as np

from ocm_core import backend
from ocm_skills.trajectory import JointTrajectory


class ExecutionStatus(enum.Enum):
    """How a trajectory execution ended."""

    DONE = 'done'  # reached the final point and settled
    TIMEOUT = 'timeout'  # the deadline came first
    CANCELED = 'canceled'  # the cancel flag was raised
    TRACKING_ERROR = 'tracking_error'  # did not settle at the final point (blocked arm)
    CONTACT = 'contact'  # a guarded move stopped at a contact (`execute_guarded`)


@dataclass
class ExecutionResult:
    """Result of `ArmInterface.execute_trajectory`."""

    status: ExecutionStatus
    duration: float  # seconds of robot time spent
    final_error: float = 0.0  # max |q - q_final| (rad)

    @property
    def ok(self) -> bool:
        """True when the trajectory was completed."""
        return self.status is ExecutionStatus.DONE


class ArmInterface(ABC):
    """What a skill needs from a robot arm with a suction gripper."""

    @abstractmethod
    def now(self) -> float:
        """Robot clock (s): simulated time in simulation, wall time on hardware."""

    @abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Current joint angles (6,), rad."""

    @abstractmethod
    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Current TCP (suction-cup tip) pose: position (3,), quaternion wxyz (4,)."""

    @abstractmethod
    def execute_trajectory(self, trajectory: JointTrajectory, *, deadline: float | None = None,
                           cancel: backend.CancelFlag | None = None) -> ExecutionResult:
        """Run a joint trajectory under position control and wait until settled.

        Stops early at robot time `deadline` (TIMEOUT) or when `cancel` is set (CANCELED).
        """

    def execute_guarded(self, trajectory: JointTrajectory, *, deadline: float | None = None,
                        cancel: backend.CancelFlag | None = None) -> ExecutionResult:
        """A guarded move (the descents of pick and place): contact may end it short of
        its last point, which the caller accepts (CONTACT or TRACKING_ERROR).

        The default runs `execute_trajectory`: a blocked arm then ends in TRACKING_ERROR
        (the in-process `SimArm`). An arm whose controller can stop at the first contact
        (a driver's guarded move, `ocm_skills.ros_arm.RosArm`) overrides it and reports
        CONTACT.
        """
        return self.execute_trajectory(trajectory, deadline=deadline, cancel=cancel)

    @abstractmethod
    def set_gripper(self, on: bool) -> None:
        """Vacuum on (`True`) or off (vent)."""

    @abstractmethod
    def gripper_on(self) -> bool:
        """Commanded vacuum state."""

    @abstractmethod
    def grasp_detected(self) -> bool:
        """Vacuum switch: an object seals the cup."""

    @abstractmethod
    def wait(self, seconds: float) -> None:
        """Let `seconds` of robot time pass (vacuum build-up, settling)."""
