"""SIGINT and SIGTERM stop the graph's new nodes cleanly (issue 10, "Faults and bad input").

The sim node and the perception node exit 0 within 2 s of either signal, the sim node
also while it runs a trajectory (the goal is answered, not left hanging); a skill server
with ``backend:=graph`` exits 0 within a few seconds of either during a running skill.
The signal helpers are `test_shutdown`'s.
"""
from __future__ import annotations

import signal
import subprocess
import threading
import time

import numpy as np
import pytest
from test_shutdown import _assert_clean, _stop_with

from harness.processes import wait_for_service, wait_until

pytestmark = pytest.mark.ros

SIGNALS = pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM],
                                  ids=['SIGINT', 'SIGTERM'])
TRAJECTORY = '/ocm/arm/follow_joint_trajectory'
#: The graph skill server cancels its skill, waits for the sim's answer, then stops.
GRAPH_STOP_BOUND_S = 5.0


def _start_sim(launch, ros_session, *params):
    from ocm_interfaces.srv import ResetWorld

    args = ['--ros-args', '-p', 'task:=b']
    for param in params:
        args += ['-p', param]
    proc = launch('ocm_sim', 'sim_node', *args)
    wait_for_service(ros_session, ResetWorld, '/ocm/sim/reset_world', timeout_s=90.0)
    return proc


@SIGNALS
def test_the_sim_node_stops_on_a_signal(launch, ros_session, sig):
    proc = _start_sim(launch, ros_session)
    code, _elapsed = _stop_with(proc, sig)
    _assert_clean(proc, code, sig)


@SIGNALS
def test_the_perception_node_stops_on_a_signal(launch, ros_session, sig):
    proc = launch('ocm_perception', 'perception_node', '--ros-args', '-p', 'task:=b')
    # It has no service: its subscription in the graph means it is up.
    assert wait_until(lambda: ros_session.node.count_subscribers('/ocm/camera/detections')
                      > 0, 60.0), proc.output()
    code, _elapsed = _stop_with(proc, sig)
    _assert_clean(proc, code, sig)


@SIGNALS
def test_the_sim_node_stops_mid_trajectory_and_answers_the_goal(launch, ros_session, sig):
    """The signal lands while the arm moves (real time: a 6 s trajectory takes 6 s): the
    goal ends CANCELED with its result sent, and the process exits 0 within 2 s."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import FollowJointTrajectory
    from ocm_interfaces.msg import ArmState
    from ocm_ros.client import wait_future
    from ocm_ros.qos import SENSOR_DATA_QOS
    from ocm_sim.ur5_description import ARM_JOINT_NAMES

    proc = _start_sim(launch, ros_session, 'real_time_factor:=1.0')
    states: list = []
    ros_session.node.create_subscription(ArmState, '/ocm/arm/state', states.append,
                                         SENSOR_DATA_QOS,
                                         callback_group=ros_session.callback_group)
    assert wait_until(lambda: states, 30.0), proc.output()
    start = np.array(states[-1].joint_positions)
    target = start + np.array([1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    client = ros_session._client('action', FollowJointTrajectory, TRAJECTORY)
    assert ros_session.wait_until_ready(client, 30.0)
    moving = threading.Event()
    goal = FollowJointTrajectory.Goal(joint_names=list(ARM_JOINT_NAMES),
                                      positions=[float(v) for v in target],
                                      time_from_start=[6.0])
    handle = wait_future(client.send_goal_async(
        goal, feedback_callback=lambda m: m.feedback.progress > 0.02 and moving.set()),
        30.0, 'goal')
    assert handle.accepted
    result = handle.get_result_async()  # asked at once, as every client does
    assert moving.wait(30.0), 'the arm never started'
    code, _elapsed = _stop_with(proc, sig)
    _assert_clean(proc, code, sig)
    answer = wait_future(result, 5.0, 'result of the goal in flight')
    assert answer.status in (GoalStatus.STATUS_CANCELED, GoalStatus.STATUS_ABORTED), \
        answer.status
    assert answer.result.error_code == FollowJointTrajectory.Result.CANCELED, \
        answer.result.error_msg
    assert not answer.result.success
    assert start[0] < answer.result.final_positions[0] < target[0] - 0.1


@SIGNALS
def test_the_graph_skill_server_stops_mid_skill(launch, ros_session, sig):
    """A signal while a pick moves the sim's arm (real time, so it is still moving): the
    skill server exits 0 within a few seconds and the goal is answered; the sim and
    perception nodes keep running and serve the next command."""
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.msg import SceneState
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.client import wait_future
    from ocm_ros.qos import LATCHED_STATE_QOS

    sim = _start_sim(launch, ros_session, 'real_time_factor:=1.0')
    perception = launch('ocm_perception', 'perception_node', '--ros-args', '-p', 'task:=b')
    skills = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=graph',
                    '-p', 'task:=b')
    scenes: list = []
    ros_session.node.create_subscription(SceneState, '/ocm/scene', scenes.append,
                                         LATCHED_STATE_QOS,
                                         callback_group=ros_session.callback_group)
    assert wait_until(lambda: scenes, 90.0), skills.output()[-3000:]
    client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
    assert ros_session.wait_until_ready(client, 30.0)
    moving = threading.Event()
    handle = wait_future(client.send_goal_async(
        ExecuteSkill.Goal(skill='pick', object_id='yellow_cube'),
        feedback_callback=lambda _m: moving.set()), 30.0, 'goal')
    assert handle.accepted
    result = handle.get_result_async()
    assert moving.wait(60.0), 'the pick never started'
    time.sleep(0.5)  # well inside the first motion
    start = time.monotonic()
    skills.signal(sig)
    try:
        code = skills.popen.wait(GRAPH_STOP_BOUND_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f'{signal.Signals(sig).name}: still running {GRAPH_STOP_BOUND_S} s later:\n'
                    f'{skills.output()[-3000:]}')
    elapsed = time.monotonic() - start
    _assert_clean(skills, code, sig)
    answer = wait_future(result, 5.0, 'result of the goal in flight')
    assert answer.result.error_code == ExecuteSkill.Result.CANCELED, answer.result.error_msg
    assert elapsed < GRAPH_STOP_BOUND_S
    # The devices are unharmed: the arm is free again (the canceled trajectory ended).
    assert sim.alive() and perception.alive()

    def reset_served() -> bool:
        reply = ros_session.call_service(ResetWorld, '/ocm/sim/reset_world',
                                         ResetWorld.Request(seed=3))
        return reply.success
    assert wait_until(reset_served, 20.0, period_s=0.5), sim.output()[-3000:]
