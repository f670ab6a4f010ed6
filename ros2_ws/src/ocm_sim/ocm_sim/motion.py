"""The simulated UR5's joint controller: the one loop that streams a joint trajectory to
the motors, one physics step at a time, and then lets the arm settle on its last point.

Both arms of the project drive the world through it: `ocm_skills.sim_arm.SimArm` (the
skills in-process) and the sim node's FollowJointTrajectory action (the skills over ROS),
so a motion means the same physics either way.
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
import enum
from typing import Callable

import numpy as np

#: Position gain of the motors (PyBullet POSITION_CONTROL).
POSITION_GAIN = 0.3


class MotionEnd(enum.Enum):
    """How a motion ended."""

    DONE = 'done'  # reached the last point and settled
    TIMEOUT = 'timeout'  # the deadline (sim time) came first
    CANCELED = 'canceled'  # the cancel flag was raised
    TRACKING_ERROR = 'tracking_error'  # did not settle at the last point (blocked arm)
    STOPPED = 'stopped'  # after_step asked to stop (a guarded move touched something)


@dataclass(frozen=True)
class SettleRule:
    """When the arm counts as arrived: every joint within ``tolerance`` (rad) of the last
    point and slower than ``velocity`` (rad/s), at most ``timeout`` (s) after the end."""

    tolerance: float = 2e-3
    velocity: float = 0.02
    timeout: float = 0.5


@dataclass
class MotionResult:
    end: MotionEnd
    duration: float  # simulated seconds
    error: float = float('nan')  # largest joint error at the end (rad), when measured


def hold(world, gain: float = POSITION_GAIN) -> None:
    """Stop where the arm is (a real controller decelerates; one step is enough here)."""
    world.set_joint_targets(world.joint_positions(), None, gain)


def follow(world, sample: Callable[[float], tuple], duration: float, final, *,
           gain: float = POSITION_GAIN, settle: SettleRule = SettleRule(), cancel=None,
           deadline: float | None = None, after_step: Callable[[float], bool] | None = None,
           lock=None) -> MotionResult:
    """Stream ``sample(t) -> (q (6,), qd (6,))`` for ``duration`` s, then settle on ``final``.

    ``cancel``: a flag with ``is_set``; ``deadline``: sim time; ``after_step(elapsed)``
    runs after every physics step (hooks, feedback, contact checks) and returns True to
    stop the motion there; ``lock``: held around every access to the world (a node
    serving reads from other threads between steps).
    """
    lock = contextlib.nullcontext() if lock is None else lock
    with lock:
        t0 = world.sim_time
    dt = world.time_step
    final = np.asarray(final, dtype=float)

    def stop(end: MotionEnd) -> MotionResult:
        with lock:
            hold(world, gain)
            return MotionResult(end, world.sim_time - t0)

    for i in range(1, int(np.ceil(duration / dt)) + 1):
        if cancel is not None and cancel.is_set:
            return stop(MotionEnd.CANCELED)
        if deadline is not None and world.sim_time >= deadline:
            return stop(MotionEnd.TIMEOUT)
        q, qd = sample(i * dt)
        with lock:
            world.set_joint_targets(q, qd, gain)
            world.step(1)
            halt = after_step is not None and after_step(world.sim_time - t0)
        if halt:
            return stop(MotionEnd.STOPPED)
    with lock:
        world.set_joint_targets(final, None, gain)
        t_settle = world.sim_time
    while True:
        with lock:
            err = float(np.max(np.abs(world.joint_positions() - final)))
            vel = float(np.max(np.abs(world.joint_velocities())))
            elapsed = world.sim_time - t0
        if err <= settle.tolerance and vel <= settle.velocity:
            return MotionResult(MotionEnd.DONE, elapsed, err)
        if deadline is not None and world.sim_time >= deadline:
            return MotionResult(MotionEnd.TIMEOUT, elapsed, err)
        if cancel is not None and cancel.is_set:
            result = stop(MotionEnd.CANCELED)
            result.error = err
            return result
        if world.sim_time - t_settle > settle.timeout:
            return MotionResult(MotionEnd.TRACKING_ERROR, elapsed, err)
        with lock:
            world.step(1)
            halt = after_step is not None and after_step(world.sim_time - t0)
        if halt:
            return stop(MotionEnd.STOPPED)
