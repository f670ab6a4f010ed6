"""Each skill moves the right object to the right place; each failure code from a real cause.

Everything is checked on physics poses (ground truth of the PyBullet world), never on the
skill's own report.
"""

from dataclasses import replace

import numpy as np
import pytest

from ocm_core import cell
from ocm_core.backend import CancelFlag
from ocm_core.markov import Outcome
from ocm_core.task import load_task


def test_arm_init_and_move(cell_b):
    cell_b.reset(0)
    r = cell_b.run('move', 'red_cube')
    assert r.outcome == Outcome.SUCCESS, r.message
    ee = cell_b.world.tcp_pose()[0]
    red = cell_b.pos('red_cube')
    assert np.allclose(ee[:2], red[:2], atol=3e-3)
    assert ee[2] == pytest.approx(red[2] + 0.025 + cell.HOVER_HEIGHT, abs=3e-3)
    assert r.duration > 0.5  # simulated seconds, not instantaneous
    r = cell_b.run('arm_init')
    assert r.outcome == Outcome.SUCCESS
    assert np.allclose(cell_b.world.tcp_pose()[0], cell.HOME_EE_POSITION, atol=3e-3)


def test_pick_then_place_on_cube(cell_b):
    cell_b.reset(1)
    red0 = cell_b.pos('red_cube').copy()
    green0 = cell_b.pos('green_block').copy()
    r = cell_b.run('pick', 'yellow_cube')
    assert r.outcome == Outcome.SUCCESS, r.message
    assert cell_b.world.held_object_id == 'yellow_cube'
    ee = cell_b.world.tcp_pose()[0]
    y = cell_b.pos('yellow_cube')
    # Hangs below the cup: centre = ee - (0, 0, h/2).
    assert np.allclose(y, ee - [0, 0, 0.025], atol=3e-3)
    r = cell_b.run('place', 'red_cube')
    assert r.outcome == Outcome.SUCCESS, r.message
    assert cell_b.world.held_object_id is None and not cell_b.world.gripper.vacuum
    y = cell_b.pos('yellow_cube')
    red = cell_b.pos('red_cube')
    assert np.allclose(red, red0, atol=2e-3)  # the base did not move
    assert np.allclose(y[:2], red[:2], atol=4e-3)
    assert y[2] == pytest.approx(red[2] + 0.05, abs=2e-3)
    assert cell_b.world.in_contact('yellow_cube', 'red_cube')
    assert np.allclose(cell_b.pos('green_block'), green0, atol=2e-3)  # bystander untouched
    # EE back at top(placed) + HOVER_HEIGHT.
    assert cell_b.world.tcp_pose()[0][2] == pytest.approx(y[2] + 0.025 + cell.HOVER_HEIGHT,
                                                         abs=3e-3)


def test_place_cylinder_into_holed_cube(cell_c):
    cell_c.reset(2)
    hc = cell_c.pos('green_holed_cube').copy()
    assert cell_c.run('pick', 'green_cylinder').outcome == Outcome.SUCCESS
    r = cell_c.run('place', 'green_holed_cube')
    assert r.outcome == Outcome.SUCCESS, r.message
    cyl = cell_c.pos('green_cylinder')
    # Down the through-hole, standing on the table, centred in the cube.
    assert np.allclose(cyl[:2], hc[:2], atol=4e-3)
    assert cyl[2] == pytest.approx(cell.TABLE_Z + 0.025, abs=2e-3)
    assert np.allclose(cell_c.pos('green_holed_cube'), hc, atol=3e-3)


def test_request_and_precondition_failures(cell_b):
    cell_b.reset(0)
    assert cell_b.run('pick', 'no_such_cube').outcome == Outcome.UNKNOWN_OBJECT
    assert cell_b.run('wave', 'red_cube').outcome == Outcome.UNKNOWN_SKILL
    before = cell_b.world.object_poses()
    r = cell_b.run('place', 'red_cube')
    assert r.outcome == Outcome.PLACE_WHILE_EMPTY and r.duration == 0.0
    assert cell_b.run('pick', 'yellow_cube').outcome == Outcome.SUCCESS
    r = cell_b.run('pick', 'red_cube')
    assert r.outcome == Outcome.PICK_WHILE_HOLDING
    assert cell_b.world.held_object_id == 'yellow_cube'
    assert cell_b.run('place', 'yellow_cube').outcome == Outcome.TARGET_OCCUPIED
    assert cell_b.run('place', 'red_cube').outcome == Outcome.SUCCESS
    # Yellow now rests on red: red is blocked for pick and occupied for place.
    assert cell_b.run('pick', 'red_cube').outcome == Outcome.OBJECT_BLOCKED
    assert cell_b.run('pick', 'green_block').outcome == Outcome.SUCCESS
    assert cell_b.run('place', 'red_cube').outcome == Outcome.TARGET_OCCUPIED
    assert cell_b.world.held_object_id == 'green_block'
    del before


def test_unreachable_object(cell_b):
    # The red cube stands 0.80 m from the base: beyond the UR5's top-down reach.
    cell_b.reset(0, positions={'red_cube': (0.80, 0.0)})
    r = cell_b.run('pick', 'red_cube')
    assert r.outcome == Outcome.UNREACHABLE
    assert np.allclose(cell_b.world.tcp_pose()[0], cell.HOME_EE_POSITION, atol=3e-3)


def test_ik_fails_out_of_reach(cell_b):
    # The solver itself (no reach pre-check): 1.1 m away, no configuration exists.
    res = cell_b.ik.solve([1.1, 0.0, 0.1], cell.EE_DOWN_QUATERNION,
                          cell_b.world.joint_positions())
    assert not res.success and res.position_error > 0.05 and 'IK failed' in res.message
    ok = cell_b.ik.solve([0.5, 0.1, 0.1], cell.EE_DOWN_QUATERNION,
                         cell_b.world.joint_positions())
    assert ok.success and ok.position_error < 1e-3
    pos, _ = cell_b.ik.fk(ok.q)
    assert np.linalg.norm(pos - [0.5, 0.1, 0.1]) < 1e-3


def test_nothing_grasped_stale_pose(cell_b):
    # Perception is 4 cm off: the cup comes down on the bare table next to the cube.
    cell_b.reset(0)
    scene = cell_b.scene()
    scene.positions[scene.index('yellow_cube'), 0] += 0.04
    y0 = cell_b.pos('yellow_cube').copy()
    r = cell_b.run('pick', 'yellow_cube', scene=scene)
    assert r.outcome == Outcome.NOTHING_GRASPED, r.message
    assert cell_b.world.held_object_id is None and not cell_b.world.gripper.vacuum
    assert np.allclose(cell_b.pos('yellow_cube'), y0, atol=2e-3)


def test_nothing_grasped_holed_cube(cell_c):
    # The cup (24 mm) comes down over the 36 mm hole: no top-face contact, no seal.
    cell_c.reset(0)
    r = cell_c.run('pick', 'blue_holed_cube')
    assert r.outcome == Outcome.NOTHING_GRASPED, r.message
    assert cell_c.world.held_object_id is None


def test_timeout_short_budget(cell_b):
    cell_b.reset(0)
    r = cell_b.run('pick', 'yellow_cube', time_budget=0.5)
    assert r.outcome == Outcome.TIMEOUT, r.message
    assert r.duration == pytest.approx(0.5, abs=0.02)


def test_an_arm_that_cannot_follow_reports_unreachable_not_timeout(cell_b):
    """A seized shoulder-pan joint (held where the skill started) stops the arm short of
    the goal with most of the time budget left: the pose was not reached (UNREACHABLE),
    the budget did not run out (it used to be reported as TIMEOUT)."""
    import pybullet as pb

    cell_b.reset(0)
    pan = float(cell_b.world.joint_positions()[0])

    def seize(w):
        pb.resetJointState(w.robot, w.arm_joints[0], pan, 0.0, physicsClientId=w.client)

    cell_b.arm.step_hooks.append(seize)
    r = cell_b.run('move', 'red_cube', time_budget=20.0)
    cell_b.arm.step_hooks.clear()
    assert r.outcome == Outcome.UNREACHABLE, r.message
    assert 'did not reach the goal' in r.message
    assert r.duration < 10.0


def test_dropped_when_constraint_removed(cell_b):
    cell_b.reset(3)
    assert cell_b.run('pick', 'yellow_cube').outcome == Outcome.SUCCESS

    def leak(world, t0=cell_b.world.sim_time):
        # The vacuum hose leaks 0.3 s into the transit.
        if world.sim_time - t0 > 0.3:
            world.break_grasp()

    cell_b.arm.step_hooks.append(leak)
    r = cell_b.run('place', 'red_cube')
    cell_b.arm.step_hooks.clear()
    assert r.outcome == Outcome.OBJECT_DROPPED, r.message
    cell_b.world.step(240)
    y = cell_b.pos('yellow_cube')
    # It fell (physics), it was not put anywhere: on the table, not on red.
    assert y[2] < 0.03 or not cell_b.world.in_contact('yellow_cube', 'red_cube')


def test_dropped_payload_exceeds_suction(make_cell):
    # A 6 kg "yellow cube" (~59 N) against a 40 N suction cup: the seal breaks on lifting.
    task = load_task('b')
    heavy = tuple(replace(o, mass=6.0) if o.id == 'yellow_cube' else o for o in task.objects)
    c = make_cell(replace(task, objects=heavy))
    try:
        c.reset(0)
        r = c.run('pick', 'yellow_cube')
        assert r.outcome == Outcome.OBJECT_DROPPED, r.message
        assert c.world.gripper.dropped and c.world.held_object_id is None
        c.world.step(240)
        assert c.pos('yellow_cube')[2] == pytest.approx(0.025, abs=3e-3)  # back on the table
    finally:
        c.close()


def test_cancel_between_phases(cell_b):
    cell_b.reset(0)
    flag = CancelFlag()
    cell_b.arm.step_hooks.append(lambda w: flag.cancel() if w.sim_time > 0.4 else None)
    r = cell_b.run('pick', 'yellow_cube', cancel=flag)
    cell_b.arm.step_hooks.clear()
    assert r.outcome == Outcome.CANCELED
    assert r.duration < 0.5


class _KinematicArm:
    """A stand-in 'driver' with no physics: proves the skills need only the ArmInterface."""

    def __init__(self, q0, ik):
        self.q, self.t, self.ik, self.vacuum, self.trajectories = np.array(q0), 0.0, ik, False, []

    def now(self):
        return self.t

    def joint_positions(self):
        return self.q.copy()

    def tcp_pose(self):
        return self.ik.fk(self.q)

    def execute_trajectory(self, trajectory, *, deadline=None, cancel=None):
        from ocm_skills.arm_interface import ExecutionResult, ExecutionStatus

        # Velocity limits hold on every segment of what a driver would receive.
        dq = np.abs(np.diff(trajectory.positions, axis=0)) / np.diff(trajectory.times)[:, None]
        assert np.all(dq <= 3.2 * 0.6 + 1e-6)
        self.trajectories.append(trajectory)
        self.q = trajectory.final.copy()
        self.t += trajectory.duration
        return ExecutionResult(ExecutionStatus.DONE, trajectory.duration)

    def set_gripper(self, on):
        self.vacuum = bool(on)

    def gripper_on(self):
        return self.vacuum

    def grasp_detected(self):
        return self.vacuum

    def wait(self, seconds):
        self.t += seconds


def test_skills_drive_any_arm_interface(cell_b):
    from ocm_skills.arm_interface import ArmInterface
    from ocm_skills.skills import SkillExecutor

    ArmInterface.register(_KinematicArm)
    scene = cell_b.reset(0)
    arm = _KinematicArm(cell_b.world.home_configuration, cell_b.ik)
    assert isinstance(arm, ArmInterface)
    ex = SkillExecutor(arm, cell_b.ik)
    r = ex.execute('pick', 'yellow_cube', scene)
    assert r.outcome == Outcome.SUCCESS and arm.vacuum
    assert len(arm.trajectories) >= 3  # pose1, down, up
    ee, _ = arm.tcp_pose()
    y = scene.positions[scene.index('yellow_cube')]
    assert np.allclose(ee, y + [0, 0, 0.025 + cell.HOVER_HEIGHT], atol=1.5e-3)
