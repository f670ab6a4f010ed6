"""The skill server cannot be knocked over (issue 8) and cancels per goal (issue 9).

Every test talks to a real skill server over DDS on the test's own domain: a node
process started with ``launch``, or (where the order of two requests must be fixed) a
node in this process whose executor the test starts itself.
"""
from __future__ import annotations

import re
import threading
import uuid

import pytest

from harness.processes import wait_for_service
from ocm_ros.client import SkillClient, wait_future

pytestmark = pytest.mark.ros

MAX_SEED = 2**63 - 1
#: The phases of a pick, in the order it runs them (the contract of ExecuteSkill feedback).
PICK_PHASES = ('lift', 'approach', 'lower', 'descend', 'grasp', 'retreat')


def _start(launch, ros_session, backend='abstract', task='b', *params):
    from ocm_interfaces.srv import RunSkill

    args = ['--ros-args', '-p', f'backend:={backend}', '-p', f'task:={task}']
    for param in params:
        args += ['-p', param]
    proc = launch('ocm_skills', 'skill_server', *args)
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    return proc


class Goal:
    """One ExecuteSkill goal: its feedback (with an event per phase) and its result."""

    def __init__(self, ros_session, skill, object_id='', timeout_s=0.0):
        from ocm_interfaces.action import ExecuteSkill

        # The session's own client: it lives as long as the session (see RosSession).
        self.client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
        assert ros_session.wait_until_ready(self.client, 30.0)
        self.feedback: list[tuple[str, float]] = []
        self.first_feedback = threading.Event()
        goal = ExecuteSkill.Goal(skill=skill, object_id=object_id, timeout_s=float(timeout_s))
        self.handle = wait_future(
            self.client.send_goal_async(goal, feedback_callback=self._on_feedback),
            30.0, 'goal')
        assert self.handle.accepted

    def _on_feedback(self, message) -> None:
        self.feedback.append((message.feedback.phase, message.feedback.progress))
        self.first_feedback.set()

    def cancel(self):
        return wait_future(self.handle.cancel_goal_async(), 30.0, 'cancel')

    def result(self, timeout_s=120.0):
        """(status, result) of the goal."""
        response = wait_future(self.handle.get_result_async(), timeout_s, 'result')
        return response.status, response.result


# -- defect 1: numeric fields in and out ---------------------------------------------------
def test_reset_world_seed_at_the_int64_limit_then_next_wraps_and_the_node_lives(
        launch, ros_session):
    proc = _start(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0)
    top = skills.reset_world(seed=MAX_SEED)
    assert top.success and top.seed == MAX_SEED, top.error_msg
    wrapped = skills.reset_world(seed=-1)  # "previous seed + 1" would overflow int64
    assert wrapped.success, wrapped.error_msg
    assert wrapped.seed == 0
    assert wrapped.scene.episode == top.scene.episode + 1
    assert skills.reset_world(seed=-1).seed == 1

    from ocm_interfaces.srv import ResetWorld

    for bad in (-2, -MAX_SEED - 1):
        refused = skills.reset_world(seed=bad)
        assert not refused.success and refused.error_code == ResetWorld.Response.FAILED
        assert 'seed must lie in [-1,' in refused.error_msg, refused.error_msg
    assert proc.alive()
    assert skills.run_skill('move', 'red_cube').success
    assert 'Traceback' not in proc.output()


# -- defect 2: finished goals are not kept for rclpy's 900 s --------------------------------
def test_a_finished_goal_is_forgotten_after_the_result_timeout(launch, ros_session):
    """Every kept goal slows each later goal down (bench/bench_action_retention.py), so
    the server keeps a result only for result_timeout_s (2 s), not rclpy's 900 s."""
    from action_msgs.msg import GoalStatus

    _start(launch, ros_session)
    goal = Goal(ros_session, 'move', 'red_cube')
    status, result = goal.result()
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success
    tick = threading.Event()
    statuses = []
    for _ in range(30):  # a late client asks again every 0.5 s, for up to 15 s
        statuses.append(goal.result()[0])
        if statuses[-1] == GoalStatus.STATUS_UNKNOWN:
            break
        tick.wait(0.5)
    assert statuses[-1] == GoalStatus.STATUS_UNKNOWN, f'still kept after 15 s: {statuses}'
    assert SkillClient(ros_session, timeout_s=30.0).execute('move', 'yellow_cube').success


# -- defect 8: huge inputs ------------------------------------------------------------------
def test_huge_names_are_refused_short_and_not_logged(launch, ros_session):
    from ocm_interfaces.action import ExecuteSkill

    proc = _start(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=60.0)
    huge = 'x' * (10 * 1024 * 1024)
    answers = [skills.run_skill('pick', huge), skills.execute('pick', huge),
               skills.run_skill(huge, 'red_cube'), skills.execute(huge, '')]
    for answer in answers:
        assert answer.error_code == ExecuteSkill.Result.INVALID_REQUEST, answer.error_msg[:300]
        assert len(answer.error_msg) < 500
        assert 'limit is 256' in answer.error_msg
    unknown = skills.run_skill('pick', 'y' * 200)  # within the cap: unknown, clipped echo
    assert unknown.error_code == ExecuteSkill.Result.UNKNOWN_OBJECT
    assert len(unknown.error_msg) < 500 and '(200 chars)' in unknown.error_msg
    assert skills.run_skill('move', 'red_cube').success
    assert proc.alive()
    assert len(proc.output()) < 50_000, 'the huge names were echoed into the log'


@pytest.mark.parametrize('timeout_s', [float('nan'), float('inf'), float('-inf'), -1.0,
                                       3601.0, 3e38])
def test_bad_time_budgets_are_invalid_requests(launch, ros_session, timeout_s):
    from ocm_interfaces.action import ExecuteSkill

    _start(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0)
    for answer in (skills.run_skill('move', 'red_cube', timeout_s=timeout_s),
                   skills.execute('move', 'red_cube', timeout_s=timeout_s)):
        assert answer.error_code == ExecuteSkill.Result.INVALID_REQUEST, answer.error_msg
        assert 'timeout_s' in answer.error_msg
    assert skills.run_skill('move', 'red_cube', timeout_s=0.0).success  # 0: the default
    assert skills.run_skill('move', 'yellow_cube', timeout_s=3600.0).success


# -- defect 11: messages name the skill that was asked --------------------------------------
def test_precondition_messages_name_the_skill_that_was_asked(launch, ros_session):
    from ocm_interfaces.action import ExecuteSkill

    _start(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0)
    assert skills.run_skill('pick', 'yellow_cube').success
    move = skills.run_skill('move', 'yellow_cube')
    assert move.error_code == ExecuteSkill.Result.TARGET_OCCUPIED
    assert move.error_msg.startswith('move(yellow_cube):'), move.error_msg
    assert 'place' not in move.error_msg
    place = skills.run_skill('place', 'yellow_cube')
    assert place.error_code == ExecuteSkill.Result.TARGET_OCCUPIED
    assert place.error_msg.startswith('place(yellow_cube):'), place.error_msg
    pick = skills.execute('pick', 'red_cube')
    assert pick.error_code == ExecuteSkill.Result.PICK_WHILE_HOLDING
    assert pick.error_msg.startswith('pick(red_cube):'), pick.error_msg


# -- defect 10: start and run-time parameters are range-checked -----------------------------
@pytest.mark.parametrize('param, words', [
    ('default_timeout_s:=-1.0', 'default_timeout_s'),
    ('default_timeout_s:=0.0', 'default_timeout_s'),
    ('pose_noise_std:=-1.0', 'pose_noise_std'),
    ('backend:=quantum', 'backend'),
    ('seed:=-5', 'seed'),
    ('frame_id:=bad_frame!', 'frame_id'),
    ('result_timeout_s:=0.0', 'result_timeout_s'),
])
def test_a_bad_start_parameter_is_refused_with_exit_code_2(launch, param, words):
    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
                  '-p', param)
    code = proc.popen.wait(60.0)
    log = proc.output()
    assert code == 2, log
    assert f'skill_server: parameter {words}' in log, log
    assert 'Traceback' not in log, log


def test_run_time_parameter_changes_are_range_checked(launch, ros_session):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    _start(launch, ros_session)

    def set_param(name, value):
        request = SetParameters.Request(parameters=[Parameter(name, value=value)
                                                    .to_parameter_msg()])
        response = ros_session.call_service(SetParameters, '/skill_server/set_parameters',
                                            request)
        return response.results[0]

    refused = set_param('default_timeout_s', -1.0)
    assert not refused.successful and 'default_timeout_s' in refused.reason
    assert not set_param('default_timeout_s', float('nan')).successful
    assert not set_param('backend', 'physics').successful  # read-only
    assert not set_param('pose_noise_std', 0.01).successful  # read-only
    assert set_param('default_timeout_s', 5.0).successful
    skills = SkillClient(ros_session, timeout_s=30.0)
    assert skills.run_skill('move', 'red_cube').success  # still serving, with 5 s


# -- world id -------------------------------------------------------------------------------
def test_every_scene_carries_the_world_id_of_this_start(launch, ros_session):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from ocm_interfaces.msg import SceneState

    proc = _start(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0)
    first = skills.reset_world(seed=3).scene.world_id
    assert re.fullmatch(r'[0-9a-f]{32}', first), first
    assert skills.run_skill('move', 'red_cube').scene.world_id == first
    assert skills.execute('arm_init').scene.world_id == first
    latched = threading.Event()
    seen = []
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    ros_session.node.create_subscription(
        SceneState, '/ocm/scene', lambda m: (seen.append(m.world_id), latched.set()), qos,
        callback_group=ros_session.callback_group)
    assert latched.wait(30.0)
    assert seen[-1] == first
    proc.stop()
    _start(launch, ros_session)
    assert skills.reset_world(seed=3).scene.world_id not in ('', first)


# -- defect 12: feedback streams the real phases ---------------------------------------------
def test_physics_pick_streams_its_phases_with_rising_progress(launch, ros_session):
    from action_msgs.msg import GoalStatus

    _start(launch, ros_session, 'physics')
    goal = Goal(ros_session, 'pick', 'yellow_cube')
    status, result = goal.result()
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.error_msg
    phases = [phase for phase, _ in goal.feedback]
    progress = [value for _, value in goal.feedback]
    assert phases[-1] == 'done' and progress[-1] == 1.0
    steps = phases[:-1]
    assert len(set(steps)) >= 3, phases
    order = [PICK_PHASES.index(p) for p in steps]  # each a phase of pick ...
    assert order == sorted(order), phases  # ... in the order pick runs them
    assert {'descend', 'grasp', 'retreat'} <= set(steps), phases
    assert all(0.0 <= p <= 1.0 for p in progress)
    assert progress == sorted(progress), progress


# -- defect 13 / issue 9: one goal at a time, cancel per goal -------------------------------
@pytest.fixture
def physics_server(ros_domain):
    """A physics skill server in this process, spun by its own executor, with a gate on
    the physics step (SimArm.step_hooks, the arm's fault-injection seam): while the gate
    is closed, a skill that has started holds the arm and does not move on."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from ocm_skills.skill_server_node import SkillServerNode

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = SkillServerNode(context=context, parameter_overrides=[
        Parameter('backend', value='physics'), Parameter('task', value='b')])
    executor = MultiThreadedExecutor(num_threads=3, context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    gate = threading.Event()
    gate.set()
    node.backend.arm.step_hooks.append(lambda _world: gate.wait(60.0))

    class Server:
        def __init__(self):
            self.node = node
            self.gate = gate

    try:
        yield Server()
    finally:
        gate.set()
        node.stop()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        context.try_shutdown()
        thread.join(5.0)


def test_busy_while_a_physics_goal_holds_the_arm(physics_server, ros_session):
    """Deterministic: the other requests are sent while the first goal's skill is held
    at its first physics step."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    physics_server.gate.clear()
    skills = SkillClient(ros_session, timeout_s=60.0)
    first = Goal(ros_session, 'pick', 'yellow_cube')
    assert first.first_feedback.wait(60.0)
    busy_goal = Goal(ros_session, 'move', 'red_cube')
    busy_status, busy = busy_goal.result()
    busy_service = skills.run_skill('arm_init')
    busy_reset = skills.reset_world(seed=1)
    physics_server.gate.set()
    status, result = first.result()
    assert busy_status == GoalStatus.STATUS_ABORTED
    for answer in (busy, busy_service, busy_reset):
        assert answer.error_code == ExecuteSkill.Result.BUSY, answer.error_msg
        assert 'busy' in answer.error_msg
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.error_msg


def test_cancel_during_execution_ends_canceled(physics_server, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    physics_server.gate.clear()
    goal = Goal(ros_session, 'pick', 'yellow_cube')
    assert goal.first_feedback.wait(60.0)
    assert len(goal.cancel().goals_canceling) == 1
    physics_server.gate.set()
    status, result = goal.result()
    assert status == GoalStatus.STATUS_CANCELED
    assert result.error_code == ExecuteSkill.Result.CANCELED
    assert not result.scene.gripper_closed  # stopped before the grasp
    phases = [phase for phase, _ in goal.feedback]
    assert len(phases) == 2 and phases[-1] == 'done', phases  # no phase after the cancel
    after = SkillClient(ros_session, timeout_s=60.0).execute('pick', 'yellow_cube')
    assert after.success, after.error_msg  # the next goal is not canceled by the old cancel


def test_a_cancel_of_another_goal_does_not_stop_the_running_one(physics_server,
                                                                  ros_session):
    """Goal B's cancel is sent right behind its goal request, so it reaches the server
    while B is still active; the running goal A must not see it."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    physics_server.gate.clear()
    running = Goal(ros_session, 'pick', 'yellow_cube')
    assert running.first_feedback.wait(60.0)
    others = [_GoalWithEarlyCancel(ros_session, ExecuteSkill.Goal(skill='arm_init'))
              for _ in range(6)]
    codes = {other.result()[1].error_code for other in others}
    physics_server.gate.set()
    status, result = running.result()
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.error_msg
    assert codes <= {ExecuteSkill.Result.BUSY, ExecuteSkill.Result.CANCELED}


class _GoalWithEarlyCancel:
    """A goal whose cancel request is sent right behind the goal request (same goal id),
    before the server has even accepted it."""

    def __init__(self, ros_session, goal):
        from action_msgs.msg import GoalInfo
        from action_msgs.srv import CancelGoal
        from unique_identifier_msgs.msg import UUID

        from ocm_interfaces.action import ExecuteSkill

        self.client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
        canceller = ros_session._client('service', CancelGoal,
                                        '/ocm/execute_skill/_action/cancel_goal')
        assert ros_session.wait_until_ready(self.client, 30.0)
        assert canceller.wait_for_service(timeout_sec=30.0)
        goal_id = UUID(uuid=list(uuid.uuid4().bytes))
        self.sent = self.client.send_goal_async(goal, goal_uuid=goal_id)
        self.cancel_sent = canceller.call_async(CancelGoal.Request(
            goal_info=GoalInfo(goal_id=goal_id)))

    def result(self):
        handle = wait_future(self.sent, 30.0, 'goal')
        assert handle.accepted
        response = wait_future(handle.get_result_async(), 120.0, 'result')
        wait_future(self.cancel_sent, 30.0, 'cancel')
        return response.status, response.result


@pytest.fixture
def in_process_server(ros_domain):
    """A skill server in this process on the test's domain, and a starter for its
    executor: requests sent before ``start()`` wait in DDS, and a single-threaded
    executor then takes a goal and its cancel in the order rclpy defines (goal first,
    cancel second, the goal's execution after both)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from ocm_skills.skill_server_node import SkillServerNode

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = SkillServerNode(context=context, parameter_overrides=[
        Parameter('backend', value='abstract'), Parameter('task', value='b')])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)

    class Server:
        def __init__(self):
            self.node = node

        def start(self):
            thread.start()

    try:
        yield Server()
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        context.try_shutdown()
        thread.join(5.0)


def test_a_cancel_that_arrives_before_execution_is_not_lost(in_process_server, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    goal = _GoalWithEarlyCancel(ros_session, ExecuteSkill.Goal(skill='pick',
                                                               object_id='yellow_cube'))
    # Let both requests reach the server's DDS readers before its executor takes work.
    threading.Event().wait(1.0)
    in_process_server.start()
    status, result = goal.result()
    assert status == GoalStatus.STATUS_CANCELED, result.error_msg
    assert result.error_code == ExecuteSkill.Result.CANCELED
    assert result.error_msg == 'canceled before it started'
    assert result.scene.held_object_id == '' and not result.scene.gripper_closed  # not moved
    assert in_process_server.node.backend.scene.held is None


# -- defect 1: any exception in execute, and an unsendable result ---------------------------
def test_an_exception_inside_a_skill_gives_internal_error_and_the_node_serves_on(
        physics_server, ros_session):
    """Fault injection through SimArm.step_hooks: the physics step raises mid-skill."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    def fault(world):
        if world.sim_time > 0.2:
            raise RuntimeError('z' * 5000 + ' motor driver fault \ud800')

    hooks = physics_server.node.backend.arm.step_hooks
    hooks.append(fault)
    goal = Goal(ros_session, 'move', 'red_cube')
    status, result = goal.result()
    assert status == GoalStatus.STATUS_ABORTED
    assert result.error_code == ExecuteSkill.Result.INTERNAL_ERROR
    assert 'RuntimeError' in result.error_msg and len(result.error_msg) < 500
    hooks.remove(fault)
    again = SkillClient(ros_session, timeout_s=60.0)
    assert again.execute('arm_init').success
    assert again.run_skill('move', 'red_cube').success


def test_an_unsendable_result_becomes_an_internal_error_result():
    from ocm_interfaces.action import ExecuteSkill
    from ocm_ros.node_config import serialisation_error
    from ocm_skills.skill_server_node import sendable_result

    good = ExecuteSkill.Result(success=True)
    assert sendable_result(good) == (good, None)
    for broken in (ExecuteSkill.Result(error_msg='\ud800'), ExecuteSkill.Result()):
        broken.scene.episode = -1 if not broken.error_msg else 0
        assert serialisation_error(broken) is not None
        fixed, reason = sendable_result(broken)
        assert reason is not None
        assert serialisation_error(fixed) is None
        assert not fixed.success and fixed.error_code == ExecuteSkill.Result.INTERNAL_ERROR
        assert 'not sendable' in fixed.error_msg
