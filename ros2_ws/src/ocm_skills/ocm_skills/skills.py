"""The four skills of Liu et al. 2020 (section III.A, Figure 1) over an `ArmInterface`.

`SkillExecutor.execute(skill, object_id, scene)` is the whole API: plain objects in (the
skill name, an object id, the current `ocm_core.scene.Scene` as perceived), a
`SkillResult` out (an `Outcome` code, a message, the robot seconds it took). The executor
holds no locks and no globals; a ROS action server wraps it and adds the one-goal-at-a-time
lock. Cancellation is cooperative: a `CancelFlag` is checked between phases and while a
trajectory runs. An optional ``feedback(phase, progress)`` callable hears the start of
every phase (`PHASES`), with a progress in [0, 1) that never decreases within a skill.

Motions (all with the tool pointing down, `cell.EE_DOWN_QUATERNION`):

- vertical segments (pick/place approach and retreat, lifting before a transit, lowering
  after it) are straight TCP lines sampled every `line_step` and solved by IK;
- transits between hover poses are joint-space moves at the hover height, lifted first /
  lowered last so a carried object never sweeps through a stack.

Requests and preconditions are checked by `ocm_core.markov.check_action`, the function
the abstract backend uses, so both refuse the same actions with the same messages.
"""

from dataclasses import dataclass
import math
import time

import numpy as np

from ocm_core import cell
from ocm_core.backend import CancelFlag, FeedbackFn, SkillResult
from ocm_core.markov import (
    check_action,
    fits_into,
    hover_position,
    Outcome,
    place_position,
    retreat_heights,
)
from ocm_sim import ur5_description as ur5
from ocm_skills.arm_interface import ArmInterface, ExecutionStatus
from ocm_skills.ik import IKSolver
from ocm_skills.trajectory import time_path

#: The phases of each skill in the order they run; a phase that is not needed (no lift
#: when the arm is already high enough) is skipped. Feedback reports a phase when it
#: starts, with progress = its index / the number of phases.
PHASES = {
    'arm_init': ('lift', 'transit', 'lower'),
    'move': ('lift', 'transit', 'lower'),
    'pick': ('lift', 'approach', 'lower', 'descend', 'grasp', 'retreat'),
    'place': ('lift', 'approach', 'lower', 'descend', 'release', 'retreat'),
}


@dataclass
class SkillConfig:
    """Motion and gripper parameters of the skills."""

    hover_height: float = cell.HOVER_HEIGHT
    joint_speed_scale: float = 0.6  # fraction of the URDF velocity limits
    joint_acceleration: float = 4.0  # rad/s^2, every joint
    line_speed: float = 0.25  # m/s, straight TCP segments
    line_step: float = 0.01  # m between IK samples of a straight segment
    press_depth: float = 0.0005  # m below the top face at pose2 (cup lip compresses)
    vacuum_time: float = 0.15  # s for the vacuum to build before checking the switch
    release_time: float = 0.25  # s after venting, the object settles
    place_clearance: float = 0.003  # m above the rest pose where the object is let go
    time_budget: float = 30.0  # robot seconds per skill before TIMEOUT
    vertical_tolerance: float = 0.01  # m: smaller height changes need no lift/lower


class _AbortError(Exception):
    """Internal: a phase failed with an outcome."""

    def __init__(self, outcome: Outcome, message: str):
        super().__init__(message)
        self.outcome = outcome
        self.message = message


class SkillExecutor:
    """Runs arm_init / move / pick / place on an arm; stateless between calls."""

    def __init__(self, arm: ArmInterface, ik: IKSolver | None = None,
                 config: SkillConfig | None = None):
        self.arm = arm
        self.ik = ik if ik is not None else IKSolver()
        self.config = config or SkillConfig()
        self.down = np.array(cell.EE_DOWN_QUATERNION, dtype=float)
        self.home = np.array(cell.HOME_EE_POSITION, dtype=float)

    # --- entry point ------------------------------------------------------------------------
    def execute(self, skill: str, object_id: str | None, scene, *,
                cancel: CancelFlag | None = None,
                time_budget: float | None = None,
                feedback: FeedbackFn | None = None) -> SkillResult:
        """Run one skill on the scene the robot believes in; never raises on failure.

        ``feedback(phase, progress)`` is called as each phase of `PHASES[skill]` starts.
        """
        wall0 = time.perf_counter()
        t0 = self.arm.now()
        budget = self.config.time_budget if time_budget is None else float(time_budget)
        self._deadline = t0 + budget
        self._cancel = cancel
        self._phases = []
        self._feedback = feedback
        self._plan = PHASES.get(skill, ())
        self._phase_index = -1
        try:
            outcome, message = self._dispatch(skill, object_id, scene)
        except _AbortError as e:
            outcome, message = e.outcome, e.message
        if outcome != Outcome.SUCCESS and self.arm.gripper_on() and not self.arm.grasp_detected():
            # Aborted with suction on and nothing held (e.g. a timeout while the vacuum
            # built): vent, or the cup grabs whatever it touches next.
            self.arm.set_gripper(False)
        return SkillResult(skill, object_id, outcome, message, self.arm.now() - t0,
                           time.perf_counter() - wall0, list(self._phases))

    def _dispatch(self, skill, object_id, scene):
        outcome, message, _k, obj = check_action(scene, skill, object_id)
        if outcome != Outcome.SUCCESS:
            return outcome, message
        return getattr(self, f'_{skill}')(scene, obj)

    def _phase(self, name: str) -> None:
        """Announce the start of phase ``name`` of the running skill (`PHASES`)."""
        later = [i for i, p in enumerate(self._plan) if p == name and i > self._phase_index]
        if not later:
            return  # not a phase of this skill, or announced already
        index = later[0]
        self._phase_index = index
        if self._feedback is not None:
            self._feedback(name, index / len(self._plan))

    # --- skills ---------------------------------------------------------------------------
    def _arm_init(self, scene, _obj):
        holding = self.arm.grasp_detected()
        self._transit(self.home, 'home', phase='transit')
        self._check_holding(holding, 'arm_init')
        return Outcome.SUCCESS, 'at home'

    def _move(self, scene, obj):
        holding = scene.held is not None
        hover = self._hover(scene, obj)
        self._transit(hover, f'hover over {scene.object_ids[obj]}', phase='transit')
        self._check_holding(holding, 'move')
        return Outcome.SUCCESS, f'above {scene.object_ids[obj]}'

    def _pick(self, scene, obj):
        oid = scene.object_ids[obj]
        pose1 = self._hover(scene, obj)
        pose2 = np.array([pose1[0], pose1[1], scene.top(obj) - self.config.press_depth])
        self._require_reachable(pose2, f'pick({oid}) grasp pose')
        self._transit(pose1, f'pose1 over {oid}', phase='approach')
        self._phase('descend')
        self._line(pose2, f'down to the top face of {oid}', guarded=True)
        self._phase('grasp')
        self.arm.set_gripper(True)
        self._wait(self.config.vacuum_time)
        if not self.arm.grasp_detected():
            self.arm.set_gripper(False)
            self._phase('retreat')
            self._line(pose1, 'retreat (nothing grasped)', fail_on_abort=False)
            return Outcome.NOTHING_GRASPED, (f'pick({oid}): no vacuum seal on the top face '
                                             'of the object')
        self._phase('retreat')
        self._line(pose1, f'lift {oid} to pose1')
        self._check_holding(True, f'pick({oid})')
        return Outcome.SUCCESS, f'holding {oid}'

    def _place(self, scene, tgt):
        held = scene.held
        tid, hid = scene.object_ids[tgt], scene.object_ids[held]
        into = fits_into(scene, held, tgt)
        h = scene.height(held)
        rest = place_position(scene, tgt)
        rest_z = rest[2]
        # Keep the grasp offset the cup actually has (ee - centre of the held object).
        offset = scene.ee_position - scene.positions[held]
        pose1 = self._hover(scene, tgt)
        pose1[:2] = rest[:2] + offset[:2]
        release = rest + offset + np.array([0.0, 0.0, self.config.place_clearance])
        retreat = np.array([rest[0], rest[1],
                            retreat_heights(rest_z, h, self.config.hover_height)])
        retreat[:2] += offset[:2]
        self._require_reachable(release, f'place({tid}) release pose')
        self._transit(pose1, f'pose1 over {tid}', phase='approach')
        self._check_holding(True, f'place({tid})')
        self._phase('descend')
        self._line(release, f'lower {hid} {"into" if into else "onto"} {tid}', guarded=True)
        self._check_holding(True, f'place({tid})')
        self._phase('release')
        self.arm.set_gripper(False)
        self._wait(self.config.release_time)
        self._phase('retreat')
        self._line(retreat, 'retreat to pose1')
        return Outcome.SUCCESS, f'{hid} {"in" if into else "on"} {tid}'

    # --- helpers --------------------------------------------------------------------------
    def _hover(self, scene, obj) -> np.ndarray:
        """The model's hover pose (markov.hover_position) at the configured height."""
        return hover_position(scene, obj, self.config.hover_height)

    @staticmethod
    def _require_reachable(position, what) -> None:
        if not cell.reachable(position):
            r = math.hypot(position[0], position[1])
            raise _AbortError(Outcome.UNREACHABLE, f'{what} {np.round(position, 3).tolist()} is '
                                              f'outside the reach (radius {r:.3f} m)')

    def _check_holding(self, expected: bool, what: str) -> None:
        if expected and not self.arm.grasp_detected():
            self.arm.set_gripper(False)  # vent: the cup must not grab whatever it meets next
            raise _AbortError(Outcome.OBJECT_DROPPED, f'{what}: vacuum lost, object dropped')

    def _check_cancel(self) -> None:
        if self._cancel is not None and self._cancel.is_set:
            raise _AbortError(Outcome.CANCELED, 'canceled')

    def _wait(self, seconds: float) -> None:
        self._check_cancel()
        remaining = self._deadline - self.arm.now()
        if remaining < seconds:
            self.arm.wait(max(0.0, remaining))
            raise _AbortError(Outcome.TIMEOUT, 'time budget exhausted')
        self.arm.wait(seconds)

    def _limits(self):
        v = ur5.JOINT_VELOCITY_LIMITS * self.config.joint_speed_scale
        a = np.full(6, self.config.joint_acceleration)
        return v, a

    def _solve(self, position, seed, what):
        res = self.ik.solve(position, self.down, seed)
        if not res.success:
            raise _AbortError(Outcome.UNREACHABLE, f'{what}: {res.message}')
        return res.q

    def _run(self, waypoints, tcp_points, what, line: bool, fail_on_abort: bool = True,
             guarded: bool = False):
        self._check_cancel()
        v, a = self._limits()
        traj = time_path(waypoints, v, a, tcp_points=tcp_points,
                         max_tcp_speed=self.config.line_speed if line else None)
        self._phases.append(what)
        # An arm without execute_guarded (a duck-typed driver) runs guarded moves as plain ones.
        run = (getattr(self.arm, 'execute_guarded', self.arm.execute_trajectory) if guarded
               else self.arm.execute_trajectory)
        res = run(traj, deadline=self._deadline, cancel=self._cancel)
        if res.ok or not fail_on_abort:
            return
        if guarded and res.status in (ExecutionStatus.TRACKING_ERROR, ExecutionStatus.CONTACT):
            return  # a guarded move may end in contact short of its goal (cup on the face)
        if res.status is ExecutionStatus.CANCELED:
            raise _AbortError(Outcome.CANCELED, f'canceled during {what}')
        if res.status is ExecutionStatus.TIMEOUT:
            raise _AbortError(Outcome.TIMEOUT, f'time budget exhausted during {what}')
        # Stopped short of the goal without contact being allowed (arm blocked, a joint
        # that cannot follow): the pose was not reached, whatever the time left.
        raise _AbortError(Outcome.UNREACHABLE, f'{what}: arm did not reach the goal '
                                               f'(error {res.final_error:.4f} rad)')

    def _line(self, goal, what, fail_on_abort: bool = True, guarded: bool = False) -> None:
        """Straight TCP segment from the current pose to `goal` (`guarded`: contact may
        stop it short of the goal, e.g. the cup pressing on a top face)."""
        start, _ = self.arm.tcp_pose()
        goal = np.asarray(goal, dtype=float)
        n = max(1, int(math.ceil(np.linalg.norm(goal - start) / self.config.line_step)))
        q = self.arm.joint_positions()
        qs, xs = [q], [start]
        for i in range(1, n + 1):
            x = start + (goal - start) * i / n
            q = self._solve(x, q, what)
            qs.append(q)
            xs.append(x)
        self._run(np.array(qs), np.array(xs), what, line=True, fail_on_abort=fail_on_abort,
                  guarded=guarded)

    def _transit(self, goal, what, phase: str = 'transit') -> None:
        """Lift first / lower last, joint-space move at the higher of the two heights.

        Feedback phases: 'lift', then ``phase`` (the joint-space move), then 'lower'.
        """
        start, _ = self.arm.tcp_pose()
        goal = np.asarray(goal, dtype=float)
        self._require_reachable(goal, what)
        tol = self.config.vertical_tolerance
        if goal[2] > start[2] + tol:
            self._phase('lift')
            self._line(np.array([start[0], start[1], goal[2]]), f'lift before {what}')
            start, _ = self.arm.tcp_pose()
        via = np.array([goal[0], goal[1], start[2]]) if start[2] > goal[2] + tol else goal
        q0 = self.arm.joint_positions()
        if np.linalg.norm(via[:2] - start[:2]) > 1e-3 or abs(via[2] - start[2]) > 1e-3:
            self._phase(phase)
            q1 = self._solve(via, q0, what)
            self._run(np.array([q0, q1]), None, what, line=False)
        if via is not goal:
            self._phase('lower')
            self._line(goal, f'lower to {what}')
