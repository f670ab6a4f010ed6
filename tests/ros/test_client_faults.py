"""A client notices a dead server within seconds, and every wait honours its timeout.

The servers are real node processes killed with SIGKILL in the middle of a call. A
SIGSTOP first freezes the server at a known point (it can neither answer nor announce
itself any more), so the call is certainly still waiting when the SIGKILL lands; the time
to notice is counted from the SIGSTOP.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time

import pytest

from harness.processes import wait_for_service, wait_until
from ocm_ros.client import RosCallError, ServerDiedError, SkillClient

pytestmark = pytest.mark.ros

#: The issue's bound on noticing a dead server (the Fast DDS lease is 2 s).
NOTICE_BOUND_S = 5.0


def _skill_server(launch, session, backend='physics'):
    from ocm_interfaces.srv import RunSkill

    # Real time on physics: an unpaced pick (0.12 s) can finish before a SIGSTOP sent on
    # its first feedback lands.
    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', f'backend:={backend}',
                  '-p', 'task:=b', '-p', 'real_time_factor:=1.0')
    wait_for_service(session, RunSkill, '/ocm/run_skill')
    return proc


def _in_thread(call):
    """Run ``call()`` in a thread; returns (thread, outcome dict with 'error' or 'value')."""
    outcome: dict = {}

    def run():
        try:
            outcome['value'] = call()
        except Exception as err:  # noqa: BLE001 - the test inspects it
            outcome['error'] = err
        outcome['at'] = time.monotonic()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, outcome


def test_a_pick_goal_ends_with_server_died_soon_after_the_server_is_killed(launch,
                                                                         ros_session):
    """ExecuteSkill on the physics server: killed during the pick, not noticed at 30 s."""
    proc = _skill_server(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0)
    frozen_at: list[float] = []
    first_feedback = threading.Event()

    def on_feedback(_feedback) -> None:
        if not first_feedback.is_set():
            proc.signal(signal.SIGSTOP)  # mid-pick: the arm has started its approach
            frozen_at.append(time.monotonic())
            first_feedback.set()

    thread, outcome = _in_thread(lambda: skills.execute('pick', 'yellow_cube',
                                                        feedback=on_feedback))
    assert first_feedback.wait(30.0), 'no feedback from the pick'
    proc.signal(signal.SIGKILL)
    thread.join(40.0)
    assert 'value' not in outcome, f'the pick finished before the kill: {outcome}'
    err = outcome['error']
    assert isinstance(err, ServerDiedError) and 'server died' in str(err), err
    assert outcome['at'] - frozen_at[0] < NOTICE_BOUND_S, str(err)


def test_a_service_call_ends_with_server_died_soon_after_the_server_is_killed(launch,
                                                                            ros_session):
    from ocm_interfaces.srv import RunSkill

    proc = _skill_server(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0)
    proc.signal(signal.SIGSTOP)
    frozen_at = time.monotonic()
    thread, outcome = _in_thread(lambda: skills.run_skill('pick', 'yellow_cube'))
    client = ros_session._client('service', RunSkill, '/ocm/run_skill')
    # The request is out once the client tracks it; the frozen server cannot answer it.
    assert wait_until(lambda: client._pending_requests or outcome, 10.0)
    proc.signal(signal.SIGKILL)
    thread.join(40.0)
    err = outcome.get('error')
    assert isinstance(err, ServerDiedError), outcome
    assert "service '/ocm/run_skill': server died" in str(err)
    assert outcome['at'] - frozen_at < NOTICE_BOUND_S, str(err)


def test_a_started_process_that_exits_ends_the_call_at_once(launch, ros_session):
    """When the caller started the server (Graph, NodeProcess), its exit is enough."""
    proc = _skill_server(launch, ros_session)
    skills = SkillClient(ros_session, timeout_s=30.0, processes={'skill_server': proc})
    proc.signal(signal.SIGSTOP)
    thread, outcome = _in_thread(lambda: skills.reset_world(seed=4))
    proc.signal(signal.SIGKILL)
    proc.popen.wait(10.0)
    killed_at = time.monotonic()
    thread.join(40.0)
    err = outcome.get('error')
    assert isinstance(err, ServerDiedError) and 'its process exited' in str(err), outcome
    assert outcome['at'] - killed_at < NOTICE_BOUND_S, str(err)


def test_reward_and_task_calls_honour_the_client_timeout(launch, ros_session):
    """A frozen reward node: compute_reward and set_task give up after SkillClient's
    timeout_s (1 s here), not after a fixed 10 s."""
    from ocm_interfaces.msg import SceneState
    from ocm_interfaces.srv import ComputeReward

    proc = launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    skills = SkillClient(ros_session, timeout_s=1.0)
    # Both clients are discovered and settled while the node runs: a first call's settle
    # would push the timeout towards the 2 s lease, after which the frozen node leaves
    # the graph and the call ends as "server died" instead.
    assert not skills.compute_reward(SceneState()).success  # it answers while running
    skills.set_task(task='b')
    try:
        for call in (lambda: skills.compute_reward(SceneState()),
                     lambda: skills.set_task(task='b')):
            proc.signal(signal.SIGCONT)
            assert not skills.compute_reward(SceneState()).success  # fresh traffic, lease
            proc.signal(signal.SIGSTOP)
            start = time.monotonic()
            with pytest.raises(RosCallError, match=r'no answer within 1\.0 s'):
                call()
            assert time.monotonic() - start < 1.9
    finally:
        proc.signal(signal.SIGCONT)


def test_ocm_action_send_goal_says_server_died_when_the_server_is_killed(launch,
                                                                       ros_session, ros_env):
    proc = _skill_server(launch, ros_session)
    cli = subprocess.Popen(
        [sys.executable, '-m', 'ocm_bringup.cli', 'action', 'send_goal', '/ocm/execute_skill',
         'ocm_interfaces/action/ExecuteSkill', '{skill: pick, object_id: yellow_cube}',
         '--feedback'], env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True)
    try:
        line = ''
        while not line.startswith('Feedback:'):
            line = cli.stdout.readline()
            assert line, f'send_goal ended before any feedback: {cli.stderr.read()}'
        proc.signal(signal.SIGSTOP)
        frozen_at = time.monotonic()
        proc.signal(signal.SIGKILL)
        code = cli.wait(30.0)
        waited = time.monotonic() - frozen_at
        out, err = cli.communicate(timeout=10.0)
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.wait(10.0)
    assert 'Goal finished' not in out, 'the pick finished before the kill'
    assert code == 1, (out, err)
    assert 'server died' in err and 'Traceback' not in err, err
    assert waited < NOTICE_BOUND_S, err


class _SlowSendHandle:
    """The rcl action-client handle, pausing after each request it sends (as a GIL switch
    at the wrong moment would); everything else is delegated."""

    def __init__(self, real, pause_s: float) -> None:
        self._real = real
        self._pause_s = pause_s

    def __getattr__(self, name):
        return getattr(self._real, name)

    def __enter__(self):
        return self._real.__enter__()

    def __exit__(self, *exc):
        return self._real.__exit__(*exc)

    def send_goal_request(self, request):
        sequence = self._real.send_goal_request(request)
        time.sleep(self._pause_s)
        return sequence

    def send_result_request(self, request):
        sequence = self._real.send_result_request(request)
        time.sleep(self._pause_s)
        return sequence


def test_a_response_that_beats_the_request_bookkeeping_is_not_lost(launch, ros_session):
    """rclpy 7.1 records a goal's sequence number only after sending it (ros2/rclpy#1123):
    a response handled in between was dropped and the goal waited for ever. The abstract
    server answers within the pause here, so only the session's locking client copes."""
    from ocm_interfaces.action import ExecuteSkill

    _skill_server(launch, ros_session, backend='abstract')
    client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
    assert ros_session.wait_until_ready(client, 30.0)
    real = client._client_handle
    client._client_handle = _SlowSendHandle(real, pause_s=0.3)
    try:
        status, result = ros_session.send_goal(
            ExecuteSkill, '/ocm/execute_skill', ExecuteSkill.Goal(skill='arm_init'),
            timeout_s=10.0, wait_s=5.0)
    finally:
        client._client_handle = real
    assert result.success, result.error_msg


def test_the_session_still_works_after_a_server_died(launch, ros_session):
    """A call that ended with server died leaves the session usable for a new server."""
    proc = _skill_server(launch, ros_session, backend='abstract')
    skills = SkillClient(ros_session, timeout_s=30.0)
    assert skills.reset_world(seed=1).success
    proc.signal(signal.SIGSTOP)
    thread, outcome = _in_thread(lambda: skills.reset_world(seed=2))
    proc.signal(signal.SIGKILL)
    thread.join(40.0)
    assert isinstance(outcome.get('error'), ServerDiedError), outcome
    _skill_server(launch, ros_session, backend='abstract')
    again = skills.reset_world(seed=3)
    assert again.success and again.seed == 3, again.error_msg


# -- the first request after discovery (CI lost one to a just-started server) -------------
def test_a_client_holds_its_first_request_until_discovery_settles():
    """`DiscoverySettle`: the first request after a server appears waits until
    ``settle_s`` have passed since; the next ones go at once; a server that left and came
    back is settled again; a server that never comes is no wait beyond ``wait()``."""
    from ocm_ros.client import DiscoverySettle

    # Wide enough that a loaded machine's descheduling does not look like a settle or
    # like two settles in a row.
    settle_s, at_once_s = 0.5, 0.25
    settle = DiscoverySettle(settle_s=settle_s)
    ready = [False]

    def appear() -> bool:
        ready[0] = True
        return True

    start = time.monotonic()
    assert settle.wait_ready('client', lambda: ready[0], appear)
    assert time.monotonic() - start >= settle_s
    start = time.monotonic()
    assert settle.wait_ready('client', lambda: ready[0], appear)
    assert time.monotonic() - start < at_once_s
    ready[0] = False  # the server left; its next appearance is new to its reader
    start = time.monotonic()
    assert settle.wait_ready('client', lambda: ready[0], appear)
    assert time.monotonic() - start >= settle_s
    # Another client of the same process settles on its own.
    start = time.monotonic()
    assert settle.wait_ready('other', lambda: True, appear)
    assert time.monotonic() - start >= settle_s
    start = time.monotonic()
    assert not settle.wait_ready('absent', lambda: False, lambda: False)
    assert time.monotonic() - start < at_once_s
    # A call that failed on the server forgets it: it may be back, new, by the next call.
    settle.forget('client')
    start = time.monotonic()
    assert settle.wait_ready('client', lambda: True, appear)
    assert time.monotonic() - start >= settle_s
    # An action's two services settle together: one wait, not one each.
    start = time.monotonic()
    assert settle.wait_all([('send', lambda: False, appear), ('result', lambda: False, appear)])
    assert settle_s <= time.monotonic() - start < 1.6 * settle_s


def test_a_failed_call_forgets_its_servers_and_only_a_failed_one():
    """`DiscoverySettle.forgetting`: a call that raises one of ``errors`` forgets every
    server it names (the next call settles again); another error or a success keeps them
    settled, and `forget()` without keys forgets every server."""
    from ocm_ros.client import DiscoverySettle

    settle = DiscoverySettle(settle_s=0.3)
    assert settle.wait_all([('send', lambda: True, lambda: True),
                            ('result', lambda: True, lambda: True),
                            ('other', lambda: True, lambda: True)])

    def settles(key: str) -> bool:
        start = time.monotonic()
        assert settle.wait_ready(key, lambda: True, lambda: True)
        return time.monotonic() - start >= 0.3

    with settle.forgetting('send', 'result', errors=TimeoutError):
        pass
    with pytest.raises(KeyError):
        with settle.forgetting('send', 'result', errors=TimeoutError):
            raise KeyError('not a lost server')
    assert not settles('send') and not settles('result')
    with pytest.raises(TimeoutError):
        with settle.forgetting('send', 'result', errors=TimeoutError):
            raise TimeoutError('lost')
    assert settles('send') and settles('result') and not settles('other')
    settle.forget()
    assert settles('other')


def test_a_session_settles_once_per_client(launch, ros_session):
    """Through a real server: the session's first call waits out the settle, and the
    session remembers the client's server as settled for the calls after it."""
    from ocm_ros.client import DISCOVERY_SETTLE_S

    _skill_server(launch, ros_session, backend='abstract')
    ros_session._settle.settle_s = 2.0  # far above any call's own time: it must be the wait
    skills = SkillClient(ros_session, timeout_s=30.0)
    start = time.monotonic()
    assert skills.run_skill('move', 'red_cube').success
    assert time.monotonic() - start >= 2.0
    assert DISCOVERY_SETTLE_S < 2.0
    settled = dict(ros_session._settle._ready_since)
    assert len(settled) == 1
    assert skills.run_skill('move', 'yellow_cube').success
    assert ros_session._settle._ready_since == settled  # no new appearance, no new wait


# -- rclpy's own bookkeeping may not raise in an executor task -----------------------------
def test_a_response_to_a_cancelled_request_is_dropped_not_raised(ros_domain):
    """rclpy 7.1's ActionClient raises KeyError for a goal response whose sequence number
    it knows but whose pending future a cancel removed meanwhile; in an executor task that
    is SIGSEGV under the EventsExecutor (ros2/rclpy#1641), which the arm interface and
    `RosSession` spin. `LockedActionClient` drops such a response with a warning."""
    import rclpy
    from rclpy.action import ActionClient
    from rclpy.context import Context
    from rclpy.node import Node

    from ocm_interfaces.action import FollowJointTrajectory
    from ocm_ros.client import LockedActionClient

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        node = Node('orphan_response_test', context=context, start_parameter_services=False)
        response = FollowJointTrajectory.Impl.SendGoalService.Response(accepted=True)
        for client_type, raises in ((ActionClient, KeyError), (LockedActionClient, None)):
            client = client_type(node, FollowJointTrajectory, f'ocm/test/{client_type.__name__}')
            client._goal_sequence_number_to_goal_id[7] = client._generate_random_uuid()
            handling = client.execute({'goal': (7, response)})
            with pytest.raises(raises or StopIteration):
                handling.send(None)  # the coroutine runs to its end in one step
            client.destroy()
        node.destroy_node()
    finally:
        context.try_shutdown()


@pytest.mark.parametrize('with_ocm_client', [False, True])
def test_a_future_half_built_by_a_ctrl_c_is_collected_without_a_traceback(with_ocm_client):
    """Regression: a second Ctrl-C stops the learner node at once, and its
    KeyboardInterrupt can land inside rclpy's ``Future.__init__`` (any ``call_async``).
    The half-built future's ``__del__`` then printed an AttributeError traceback
    (test_learner_node's two-signal stop saw it once). With `ocm_ros.client` loaded it
    is dropped; without, rclpy prints it, as the first case shows."""
    code = ('import gc\n'
            + ('import ocm_ros.client\n' if with_ocm_client else '')
            + 'from rclpy.task import Future\n'
            'half_built = Future.__new__(Future)  # __init__ interrupted before any field\n'
            'del half_built\n'
            'gc.collect()\n'
            'print("collected")\n')
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 0 and 'collected' in run.stdout, run.stderr
    assert ('Traceback' in run.stderr) is not with_ocm_client, run.stderr
