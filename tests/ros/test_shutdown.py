"""SIGINT and SIGTERM stop the nodes within 2 s with exit code 0 (issue 8, defect 7).

Each test starts a real node process, waits until its services answer, sends the signal
to it and waits for the exit. ``rclpy.init`` installs handlers for both signals (Jazzy:
``SignalHandlerOptions.ALL``); a SIGTERM must end as cleanly as a Ctrl-C.
"""
from __future__ import annotations

import signal
import subprocess
import threading
import time

import pytest

from harness.processes import wait_for_service

pytestmark = pytest.mark.ros

#: A node must be gone this long after the signal (the issue's bound).
STOP_BOUND_S = 2.0


def _stop_with(proc, sig) -> tuple[int, float]:
    """Send ``sig``; return (exit code, seconds to exit). Fails if it takes > 2 s."""
    start = time.monotonic()
    proc.signal(sig)
    try:
        code = proc.popen.wait(STOP_BOUND_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f'{signal.Signals(sig).name}: still running {STOP_BOUND_S} s later:\n'
                    f'{proc.output()[-3000:]}')
    return code, time.monotonic() - start


def _assert_clean(proc, code, sig) -> None:
    log = proc.output()
    assert code == 0, f'{signal.Signals(sig).name}: exit code {code}\n{log[-3000:]}'
    for bad in ('Traceback', 'Segmentation', 'exception was never retrieved'):
        assert bad not in log, f'{signal.Signals(sig).name}: {bad!r} in the log:\n{log}'


def _start_skill_server(launch, ros_session, backend, *params):
    from ocm_interfaces.srv import ResetWorld, RunSkill

    args = ['--ros-args', '-p', f'backend:={backend}', '-p', 'task:=b']
    for param in params:
        args += ['-p', param]
    proc = launch('ocm_skills', 'skill_server', *args)
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    wait_for_service(ros_session, ResetWorld, '/ocm/reset_world')
    return proc


@pytest.mark.parametrize('backend', ['abstract', 'physics'])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_the_skill_server_stops_on_a_signal(launch, ros_session, backend, sig):
    proc = _start_skill_server(launch, ros_session, backend)
    code, _elapsed = _stop_with(proc, sig)
    _assert_clean(proc, code, sig)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_the_physics_skill_server_stops_mid_skill(launch, ros_session, sig):
    """The signal lands while a pick moves the arm: the skill is canceled and its goal
    answered, the world is closed only after it stopped stepping, and the exit is clean."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill
    from ocm_ros.client import wait_future

    # At real time a pick takes seconds; unpaced it takes about 0.12 s on a quiet machine,
    # less than the node's signal poll plus a feedback's trip (CI saw it succeed first).
    proc = _start_skill_server(launch, ros_session, 'physics', 'real_time_factor:=1.0')
    client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
    assert ros_session.wait_until_ready(client, 30.0)
    moving = threading.Event()
    handle = wait_future(client.send_goal_async(
        ExecuteSkill.Goal(skill='pick', object_id='yellow_cube'),
        feedback_callback=lambda _m: moving.set()), 30.0, 'goal')
    result = handle.get_result_async()  # asked at once, as every client does
    assert moving.wait(60.0), 'the pick never started'
    code, _elapsed = _stop_with(proc, sig)
    _assert_clean(proc, code, sig)
    # The goal in flight was answered before the server left.
    answer = wait_future(result, 5.0, 'result of the goal in flight')
    assert answer.status == GoalStatus.STATUS_ABORTED
    assert answer.result.error_code == ExecuteSkill.Result.CANCELED, answer.result.error_msg


def test_the_reward_node_stops_on_sigterm(launch, ros_session):
    from ocm_interfaces.srv import ComputeReward

    proc = launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    code, _elapsed = _stop_with(proc, signal.SIGTERM)
    _assert_clean(proc, code, signal.SIGTERM)


def _start_stop_loop(launch, ros_session, package, executable, srv_type, srv_name, args,
                     rounds):
    """Start and stop one node ``rounds`` times on one domain, alternating SIGINT and
    SIGTERM; before each start, the previous node's service has left the graph."""
    probe = ros_session.node.create_client(srv_type, srv_name)
    times = []
    try:
        for round_index in range(rounds):
            assert ros_session.wait_for(lambda: not probe.service_is_ready(), 30.0), \
                f'round {round_index}: the previous {executable} is still in the graph'
            proc = launch(package, executable, '--ros-args', *args)
            assert probe.wait_for_service(timeout_sec=60.0), \
                f'round {round_index}: {executable} never came up\n{proc.output()}'
            sig = (signal.SIGINT, signal.SIGTERM)[round_index % 2]
            code, elapsed = _stop_with(proc, sig)
            _assert_clean(proc, code, sig)
            times.append(elapsed)
    finally:
        ros_session.node.destroy_client(probe)
    return times


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_skill_server_starts_and_stops_100_times(launch, ros_session):
    from ocm_interfaces.srv import RunSkill

    times = _start_stop_loop(launch, ros_session, 'ocm_skills', 'skill_server', RunSkill,
                             '/ocm/run_skill', ['-p', 'backend:=abstract'], 100)
    assert max(times) < STOP_BOUND_S


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_reward_node_starts_and_stops_100_times(launch, ros_session):
    from ocm_interfaces.srv import ComputeReward

    times = _start_stop_loop(launch, ros_session, 'ocm_learner', 'reward_node',
                             ComputeReward, '/ocm/compute_reward', ['-p', 'task:=b'], 100)
    assert max(times) < STOP_BOUND_S


class _SignalWinsTheRace:
    """The real rcl context handle, shut down right after ``ok()`` answers "yes".

    That is the interleaving of rclpy's signal thread (it shuts the rcl context down
    without the Python context's lock) with ``Context.try_shutdown``, made deterministic.
    """

    def __init__(self, handle):
        self._handle = handle

    def ok(self):
        alive = self._handle.ok()
        if alive:
            self._handle.shutdown()
        return alive

    def __enter__(self):
        return self._handle.__enter__()

    def __exit__(self, *exc):
        return self._handle.__exit__(*exc)

    def __getattr__(self, name):
        return getattr(self._handle, name)


def test_a_signal_during_shutdown_is_a_clean_stop():
    """Regression (CI, issue 8 defect 7): reward_node exited 1 with "rcl_shutdown already
    called" when its own SIGINT handler shut the context down inside try_shutdown."""
    import rclpy
    from rclpy.context import Context
    from rclpy.impl.implementation_singleton import rclpy_implementation

    from ocm_ros.node_config import shutdown_context

    for stop, must_raise in ((rclpy.try_shutdown, True), (shutdown_context, False)):
        context = Context()
        rclpy.init(context=context)
        handle = context._Context__context
        context._Context__context = _SignalWinsTheRace(handle)
        try:
            if must_raise:  # the old call: proves the injection reproduces the race
                with pytest.raises(rclpy_implementation.RCLError, match='already called'):
                    stop(context=context)
            else:
                stop(context=context)
            assert not rclpy.ok(context=context)
        finally:
            context._Context__context = handle
