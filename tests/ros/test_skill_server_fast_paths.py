"""The skill server's latency work (issue 10) keeps its behaviour.

- `ocm_ros.node_runtime.quick_inline_executor` (what ``run_node`` spins the skill server
  on): the quick callbacks (goal, cancel and result requests, parameters) run in the spin
  thread, the skills in the pool, so a BUSY answer and a cancel still arrive while a
  physics goal holds the arm, and feedback and results are as before.
- `ocm_ros.action_server.KeptResultsActionServer`: regression: rclpy's ActionServer
  registers every kept goal's result future with the server and the executor walks them
  all on every action event (0.2 ms per event with 400 goals kept, growing with
  ``result_timeout_s``); here none is registered, and every result still arrives, also
  for a result request sent before the goal has finished.
- ``log_at``: the per-skill line still reaches /rosout at INFO (WARN for a failure) from
  the skill server's logger, naming its call site.
"""
from __future__ import annotations

import threading
import time

import pytest

from ocm_ros.client import SkillClient, wait_future

pytestmark = pytest.mark.ros


def _quick_server(ros_domain, backend: str):
    """A skill server in this process on `quick_inline_executor` (as run_node spins it);
    on physics with a gate on the physics step: while the gate is closed, a skill that
    has started holds the arm."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from ocm_ros.node_runtime import quick_inline_executor
    from ocm_skills.skill_server_node import SkillServerNode

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = SkillServerNode(context=context, parameter_overrides=[
        Parameter('backend', value=backend), Parameter('task', value='b'),
        # Results kept longer than any stall: the tests count them.
        Parameter('result_timeout_s', value=60.0)])
    executor = quick_inline_executor(3, context=context)
    executor.inline = node.quick_callback
    executor.add_node(node)
    stop = threading.Event()
    spin_threads = []

    def spin():
        spin_threads.append(threading.current_thread())
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.1)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    gate = threading.Event()
    gate.set()
    if backend == 'physics':
        node.backend.arm.step_hooks.append(lambda _world: gate.wait(60.0))

    class Server:
        def __init__(self):
            self.node = node
            self.gate = gate
            self.spin_thread = thread

    try:
        yield Server()
    finally:
        gate.set()
        node.stop()
        node.wait_idle()
        stop.set()
        thread.join(5.0)
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        context.try_shutdown()


@pytest.fixture
def quick_server(ros_domain):
    """The physics skill server of `_quick_server`, with its gate."""
    yield from _quick_server(ros_domain, 'physics')


@pytest.fixture
def quick_abstract_server(ros_domain):
    yield from _quick_server(ros_domain, 'abstract')


class Goal:
    """One ExecuteSkill goal through an rclpy ActionClient, with its feedback."""

    def __init__(self, ros_session, skill, object_id=''):
        from ocm_interfaces.action import ExecuteSkill

        self.client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
        assert ros_session.wait_until_ready(self.client, 30.0)
        self.feedback: list[tuple[str, float]] = []
        self.first_feedback = threading.Event()
        self.handle = wait_future(
            self.client.send_goal_async(ExecuteSkill.Goal(skill=skill, object_id=object_id),
                                        feedback_callback=self._on_feedback), 30.0, 'goal')
        assert self.handle.accepted

    def _on_feedback(self, message) -> None:
        self.feedback.append((message.feedback.phase, message.feedback.progress))
        self.first_feedback.set()

    def result(self, timeout_s=120.0):
        response = wait_future(self.handle.get_result_async(), timeout_s, 'result')
        return response.status, response.result


def test_busy_and_cancel_answered_while_a_goal_holds_the_arm(quick_server, ros_session):
    """The quick callbacks run in the spin thread, the skill in the pool: with the skill
    held at its first physics step, a second goal, a RunSkill and a reset answer BUSY,
    and a cancel of the held goal is accepted and ends it CANCELED."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    ran_in = {}
    node = quick_server.node
    original_on_goal, original_execute = node._on_goal, node._execute_tracked

    def on_goal(request):
        ran_in.setdefault('goal', threading.current_thread())
        return original_on_goal(request)

    def execute(goal_handle):
        ran_in.setdefault('execute', threading.current_thread())
        return original_execute(goal_handle)

    node.action_server.register_goal_callback(on_goal)
    node._execute_tracked = execute
    quick_server.gate.clear()
    skills = SkillClient(ros_session, timeout_s=60.0)
    first = Goal(ros_session, 'pick', 'yellow_cube')
    assert first.first_feedback.wait(60.0)
    busy_status, busy = Goal(ros_session, 'move', 'red_cube').result()
    busy_service = skills.run_skill('arm_init')
    busy_reset = skills.reset_world(seed=1)
    canceling = wait_future(first.handle.cancel_goal_async(), 30.0, 'cancel')
    quick_server.gate.set()
    status, result = first.result()
    assert busy_status == GoalStatus.STATUS_ABORTED
    for answer in (busy, busy_service, busy_reset):
        assert answer.error_code == ExecuteSkill.Result.BUSY, answer.error_msg
    assert len(canceling.goals_canceling) == 1
    assert status == GoalStatus.STATUS_CANCELED, (status, result.error_msg)
    assert result.error_code == ExecuteSkill.Result.CANCELED
    assert first.feedback[-1] == ('done', 1.0)
    assert ran_in['goal'] is quick_server.spin_thread  # no hand-off for a goal request
    assert ran_in['execute'] is not quick_server.spin_thread  # the skill: in the pool


def _held_pick_result(server, ros_session):
    """A pick held at the physics gate whose result is requested while it runs (the
    request waits on the server), then let go: (the goal, its result response)."""
    server.gate.clear()
    goal = Goal(ros_session, 'pick', 'yellow_cube')
    assert goal.first_feedback.wait(60.0)
    pending = goal.handle.get_result_async()
    time.sleep(0.3)
    assert not pending.done()
    server.gate.set()
    return goal, wait_future(pending, 120.0, 'result')


def test_kept_results_are_not_registered_and_every_result_arrives(quick_server,
                                                                  ros_session):
    """Regression: rclpy's ActionServer put every kept goal's result future into the
    list the executor walks on each action event (the old server had one per goal)."""
    from action_msgs.msg import GoalStatus

    lean = SkillClient(ros_session, timeout_s=60.0, goals_via_services=True)
    results = [lean.execute('arm_init') for _ in range(5)]
    assert all(r.success for r in results), [r.error_msg for r in results]
    server = quick_server.node.action_server
    assert len(server._result_futures) == 5  # kept for result_timeout_s
    assert server._futures == []
    # A result request that waits on the server for a running goal still gets it.
    _goal, response = _held_pick_result(quick_server, ros_session)
    assert response.status == GoalStatus.STATUS_SUCCEEDED, response.result.error_msg
    assert response.result.success and response.result.scene.held_object_id == 'yellow_cube'


def test_a_result_response_needs_no_new_executor_task(
        quick_server, ros_session):
    """Regression: rclpy's result future handed its done callback (the result response)
    to the executor as a new task: a wake-up of the spin thread and a hand-off to the pool
    per goal. Now the response goes out at once, for a result request that waits on a
    running goal and for one that comes after its goal finished."""
    from action_msgs.msg import GoalStatus

    executor = quick_server.node.executor
    created = []
    create_task = executor.create_task

    def counting_create_task(callback, *args, **kwargs):
        created.append(getattr(getattr(callback, 'func', callback), '__name__', ''))
        return create_task(callback, *args, **kwargs)

    executor.create_task = counting_create_task
    try:
        goal, response = _held_pick_result(quick_server, ros_session)
        late = wait_future(goal.handle.get_result_async(), 30.0, 'late result')
    finally:
        executor.create_task = create_task
    for answer in (response, late):
        assert answer.status == GoalStatus.STATUS_SUCCEEDED, answer.result.error_msg
        assert answer.result.scene.held_object_id == 'yellow_cube'
    assert '_execute_goal' in created  # the count sees the server's tasks
    assert '_send_result_response' not in created


def test_on_the_abstract_backend_runskill_and_resets_run_in_the_spin_thread(
        quick_abstract_server, ros_session):
    """The abstract model's skills take microseconds: RunSkill, resets and goals run in
    the spin thread (no hand-off to the pool), with the usual answers, BUSY too when the
    arm is taken. A goal runs after the rest of its take, so that a cancel taken with it
    comes first (test_skill_server_robustness)."""
    from ocm_interfaces.action import ExecuteSkill

    node = quick_abstract_server.node
    ran_in = []
    execute, reset = node.backend.execute, node.backend.reset

    def recording(method):
        def run(*args, **kwargs):
            ran_in.append(threading.current_thread())
            return method(*args, **kwargs)
        return run

    node.backend.execute, node.backend.reset = recording(execute), recording(reset)
    skills = SkillClient(ros_session, timeout_s=60.0, goals_via_services=True)
    assert skills.reset_world(seed=4).success
    assert skills.run_skill('pick', 'yellow_cube').success
    placed = skills.run_skill('place', 'red_cube')
    assert placed.success, placed.error_msg
    assert ran_in == [quick_abstract_server.spin_thread] * 3
    assert skills.execute('arm_init').success
    assert ran_in == [quick_abstract_server.spin_thread] * 4  # the goal too
    assert node._arm_lock.acquire(timeout=10.0)  # the arm is taken: BUSY, no deadlock
    try:
        busy_service = skills.run_skill('move', 'red_cube')
        busy_reset = skills.reset_world(seed=5)
        busy_goal = skills.execute('move', 'red_cube')
    finally:
        node._arm_lock.release()
    for answer in (busy_service, busy_reset, busy_goal):
        assert answer.error_code == ExecuteSkill.Result.BUSY, answer.error_msg
    assert skills.run_skill('arm_init').success


@pytest.mark.parametrize('check_fields', [False, True])
def test_cheap_to_format_keeps_the_goal_id_a_goal_id_bytes(check_fields):
    """Regression: the goal ids went through the UUID message's ``uuid`` setter, which
    without field checks (the default, and every deserialised message) stores a plain
    ndarray again, so numpy still formatted each goal id five times per goal."""
    import numpy as np
    from unique_identifier_msgs.msg import UUID

    from ocm_ros.action_server import _GoalIdBytes, cheap_to_format

    goal_id = UUID(uuid=list(range(16)), check_fields=check_fields)
    cheap_to_format(goal_id)
    assert type(goal_id.uuid) is _GoalIdBytes
    assert str(goal_id.uuid) == str(list(range(16)))
    assert goal_id.uuid.dtype == np.uint8 and bytes(goal_id.uuid) == bytes(range(16))


def test_the_goal_ids_the_server_takes_are_cheap_to_format(quick_abstract_server,
                                                           ros_session):
    """The goal and result requests the skill server takes carry `_GoalIdBytes` goal ids
    (rclpy formats them into its debug lines, on or off), and the goal still succeeds."""
    from ocm_ros.action_server import _GoalIdBytes

    server = quick_abstract_server.node.action_server
    seen = []
    take_data = server.take_data

    def recording_take_data():
        data = take_data()
        seen.extend(type(data[kind][1].goal_id.uuid) for kind in ('goal', 'result')
                    if kind in data)
        return data

    server.take_data = recording_take_data
    try:
        skills = SkillClient(ros_session, timeout_s=60.0, goals_via_services=True)
        assert skills.reset_world(seed=4).success
        assert skills.execute('arm_init').success
    finally:
        server.take_data = take_data
    assert len(seen) >= 2 and set(seen) == {_GoalIdBytes}, seen


def test_a_result_response_that_cannot_be_sent_is_logged_not_raised(quick_server):
    """Regression: the result response now runs inside ``set_result`` or the take of a
    result request; rclpy's caught RCLError only, so anything else raised there."""
    from rclpy.task import Future

    broken = Future()
    broken.set_exception(RuntimeError('the handle is gone'))
    quick_server.node.action_server._send_result_response(None, broken)  # no raise


def test_the_per_skill_line_reaches_rosout(launch, ros_session):
    from rcl_interfaces.msg import Log

    from harness.processes import wait_for_service
    from ocm_interfaces.srv import RunSkill

    lines: list = []
    ros_session.node.create_subscription(Log, '/rosout', lines.append, 100,
                                         callback_group=ros_session.callback_group)
    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
                  '-p', 'task:=b')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill', 60.0)
    assert proc.alive()
    skills = SkillClient(ros_session, timeout_s=30.0)
    assert skills.run_skill('move', 'red_cube').success
    assert not skills.run_skill('place', 'red_cube').success  # nothing held
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not any('place(' in m.msg for m in lines):
        time.sleep(0.05)
    ours = {m.msg.split(':')[0]: m for m in lines if m.name == 'skill_server'}
    success, failure = ours.get('move(red_cube)'), ours.get('place(red_cube)')
    assert success is not None and failure is not None, [m.msg for m in lines]
    assert success.msg == 'move(red_cube): SUCCESS'
    assert success.level == Log.INFO and failure.level == Log.WARN
    assert failure.msg.startswith('place(red_cube): PLACE_WHILE_EMPTY')
    assert success.file.endswith('skill_server_node.py') and success.function == '_run'
