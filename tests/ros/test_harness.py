"""The rclpy harness: real node processes on an isolated DDS domain, real round trips."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from harness.processes import wait_for_service
from ocm_ros.client import RosCallError, SkillClient

pytestmark = pytest.mark.ros


@pytest.fixture
def skill_server(launch, ros_session):
    from ocm_interfaces.srv import RunSkill

    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
                  '-p', 'task:=b', '-p', 'seed:=3')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    return proc


@pytest.fixture
def reward_node(launch, ros_session):
    from ocm_interfaces.srv import ComputeReward

    proc = launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    return proc


def test_action_round_trip_between_two_processes(skill_server, ros_session):
    """pick then place through the ExecuteSkill action: the scene really changes."""
    skills = SkillClient(ros_session)
    feedback = []
    reset = skills.reset_world(seed=5)
    assert reset.success and reset.seed == 5
    ids = [o.id for o in reset.scene.objects]
    assert ids[:2] == ['red_cube', 'yellow_cube']
    red = reset.scene.objects[0].pose.position

    picked = skills.execute('pick', 'yellow_cube', feedback=feedback.append)
    assert picked.success, picked.error_msg
    assert picked.scene.gripper_closed and picked.scene.held_object_id == 'yellow_cube'
    placed = skills.execute('place', 'red_cube')
    assert placed.success, placed.error_msg
    yellow = placed.scene.objects[1].pose.position
    assert abs(yellow.x - red.x) < 1e-9 and abs(yellow.y - red.y) < 1e-9
    assert yellow.z == pytest.approx(red.z + 0.05)
    assert not placed.scene.gripper_closed
    assert [f.phase for f in feedback][-1] == 'done'


def test_service_round_trip_and_reward_matches_the_core(reward_node, skill_server,
                                                         ros_session):
    """The reward node's answer equals ocm_core.reward for the same scene."""
    from ocm_core.reward import make_reward_fn
    from ocm_core.task import load_task
    from ocm_ros.msg_conversions import msg_to_scene

    skills = SkillClient(ros_session)
    scene_msg = skills.reset_world(seed=11).scene
    initial = skills.compute_reward(scene_msg)
    assert initial.success, initial.error_msg
    assert not initial.task_complete
    assert initial.member_ids == ['yellow_cube']

    task = load_task('b')
    scene = msg_to_scene(scene_msg)
    expected = make_reward_fn('ocm', task, task.instantiate_target(scene))(
        task.current_configuration(scene))
    assert initial.reward == pytest.approx(float(expected.reward[0]), abs=1e-9)
    assert initial.distances == pytest.approx(expected.distances[0].tolist(), abs=1e-9)

    assert skills.run_skill('pick', 'yellow_cube').success
    done = skills.run_skill('place', 'red_cube')
    assert done.success
    final = skills.compute_reward(done.scene)
    assert final.success and final.task_complete
    assert final.reward == pytest.approx(task.r_final)
    assert final.reward > initial.reward


def test_bad_requests_get_error_responses_and_the_node_keeps_serving(skill_server,
                                                                      reward_node,
                                                                      ros_session):
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.msg import SceneState
    from ocm_interfaces.srv import ComputeReward, SetTask

    skills = SkillClient(ros_session)
    unknown = skills.run_skill('pick', 'purple_unicorn')
    assert not unknown.success
    assert unknown.error_code == ExecuteSkill.Result.UNKNOWN_OBJECT
    assert 'purple_unicorn' in unknown.error_msg
    assert skills.execute('fly', 'red_cube').error_code == ExecuteSkill.Result.UNKNOWN_SKILL
    empty = skills.run_skill('place', 'red_cube')
    assert empty.error_code == ExecuteSkill.Result.PLACE_WHILE_EMPTY
    nan = skills.run_skill('move', 'red_cube', timeout_s=float('nan'))
    assert nan.error_code == ExecuteSkill.Result.INVALID_REQUEST

    bad_task = skills.set_task(task='no_such_task')
    assert not bad_task.success and bad_task.error_code == SetTask.Response.UNKNOWN_TASK
    bad_yaml = skills.set_task(task_yaml='name: x\nobjects: [')
    assert not bad_yaml.success and bad_yaml.error_code == SetTask.Response.INVALID_TASK
    no_objects = skills.compute_reward(SceneState())
    assert not no_objects.success
    assert no_objects.error_code == ComputeReward.Response.INVALID_SCENE
    scene = skills.reset_world(seed=1).scene
    scene.objects[0].pose.position.x = float('nan')
    nan_scene = skills.compute_reward(scene)
    assert not nan_scene.success and 'NaN' in nan_scene.error_msg

    # Still serving after all of that.
    assert skill_server.alive() and reward_node.alive()
    assert skills.run_skill('move', 'red_cube').success
    good = skills.compute_reward(skills.reset_world(seed=2).scene)
    assert good.success


def test_one_goal_at_a_time_on_one_arm(launch, ros_session):
    """Requests that arrive while a (physics) skill runs are refused with BUSY.

    No race: the server paces its physics to real time (a pick takes about 3 s of wall
    time, against milliseconds for a refusal), the other requests are sent only after the
    first goal's first feedback (its pick is moving the arm), and the test checks that
    the pick was still running when their answers came back, so a BUSY answer can only
    mean "the arm was taken".
    """
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.srv import RunSkill

    launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=physics',
           '-p', 'task:=b', '-p', 'real_time_factor:=1.0')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill', timeout_s=60.0)
    skills = SkillClient(ros_session, timeout_s=120.0)
    phases: list = []
    moving = threading.Event()  # the first feedback: the pick holds the arm
    first: dict = {}

    def on_feedback(feedback) -> None:
        phases.append(feedback.phase)
        moving.set()

    def pick() -> None:
        first['result'] = skills.execute('pick', 'yellow_cube', feedback=on_feedback)

    worker = threading.Thread(target=pick)
    worker.start()
    try:
        assert moving.wait(60.0), 'the pick sent no feedback'
        # Two as ExecuteSkill action goals, two through the services.
        answers = [skills.execute('move', 'red_cube'), skills.execute('arm_init'),
                   skills.run_skill('arm_init'), skills.run_skill('move', 'red_cube')]
        still_running = worker.is_alive() and 'done' not in phases
    finally:
        worker.join(120.0)
    assert still_running, f'the pick ended before the other requests were answered: {phases}'
    for answer in answers:
        assert answer.error_code == ExecuteSkill.Result.BUSY, answer.error_msg
        assert not answer.success and 'busy' in answer.error_msg
    result = first['result']
    assert result.success, result.error_msg
    assert result.scene.held_object_id == 'yellow_cube'
    assert phases[-1] == 'done'
    # The arm is free again: the next request runs.
    assert skills.run_skill('arm_init').success


def test_missing_server_times_out_within_its_bound(ros_session):
    from ocm_interfaces.srv import ComputeReward

    start = time.monotonic()
    with pytest.raises(RosCallError, match='not available after 1.0 s'):
        ros_session.call_service(ComputeReward, '/ocm/nobody_here', ComputeReward.Request(),
                                 wait_s=1.0)
    elapsed = time.monotonic() - start
    assert 0.9 <= elapsed < 5.0


def test_wrong_request_type_is_refused_with_a_clear_error(skill_server, ros_session):
    from ocm_interfaces.srv import SetTask

    with pytest.raises(RosCallError, match='has type ocm_interfaces/srv/RunSkill, not '
                                           'ocm_interfaces/srv/SetTask'):
        ros_session.call_service(SetTask, '/ocm/run_skill', SetTask.Request(), wait_s=2.0)


def test_cli_service_call_and_send_goal_from_the_shell(skill_server, ros_env):
    base = [sys.executable, '-m', 'ocm_bringup.cli']
    call = subprocess.run(
        base + ['service', 'call', '/ocm/run_skill', 'ocm_interfaces/srv/RunSkill',
                '{skill: pick, object_id: yellow_cube}'],
        env=ros_env, capture_output=True, text=True, timeout=120)
    assert call.returncode == 0, call.stderr
    assert 'success: true' in call.stdout and 'held_object_id: yellow_cube' in call.stdout
    goal = subprocess.run(
        base + ['action', 'send_goal', '/ocm/execute_skill',
                'ocm_interfaces/action/ExecuteSkill', '{skill: place, object_id: red_cube}',
                '--feedback'],
        env=ros_env, capture_output=True, text=True, timeout=120)
    assert goal.returncode == 0, goal.stderr
    assert 'Feedback:' in goal.stdout
    assert 'Goal finished with status: SUCCEEDED' in goal.stdout
    refused = subprocess.run(
        base + ['action', 'send_goal', '/ocm/execute_skill',
                'ocm_interfaces/action/ExecuteSkill', '{skill: pick, object_id: ghost}'],
        env=ros_env, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 0
    assert 'error_code: 1' in refused.stdout and 'ABORTED' in refused.stdout


def test_node_processes_stop_on_ctrl_c_and_leave_nothing(launch, ros_session):
    from harness.processes import find_marked_processes
    from ocm_interfaces.srv import ComputeReward

    proc = launch('ocm_learner', 'reward_node')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    code = proc.stop()
    assert code == 0, f'reward node did not exit cleanly on SIGINT (code {code}):\n' \
                      f'{proc.output()}'
    assert 'Traceback' not in proc.output()
    assert proc.pid not in find_marked_processes(proc.env['OCM_TEST_PROCESS'])


def test_a_peer_that_dies_gives_a_clear_error_not_a_hang(launch, ros_session, ros_env,
                                                          tmp_path):
    """Kill the skill server: the next call fails fast, and the graph runner names it."""
    import signal

    from ocm_bringup.graph import Graph, GraphConfig
    from ocm_interfaces.srv import RunSkill

    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    proc.signal(signal.SIGKILL)
    proc.popen.wait(10.0)
    start = time.monotonic()
    # DDS may still list the dead server for up to its 2 s lease: then the call is sent
    # and ends when the server leaves the graph, with "server died", not at the timeout.
    with pytest.raises(RosCallError, match='not available|server died'):
        ros_session.call_service(RunSkill, '/ocm/run_skill', RunSkill.Request(skill='arm_init'),
                                 timeout_s=30.0, wait_s=2.0)
    assert time.monotonic() - start < 10.0

    graph = Graph(GraphConfig(task='b', backend='abstract', log_dir=str(tmp_path)),
                  env=ros_env)
    with graph:
        graph.start(ros_session)
        graph.processes['reward_node'].signal(signal.SIGKILL)
        graph.processes['reward_node'].popen.wait(10.0)
        with pytest.raises(RuntimeError, match='node reward_node died'):
            graph.check_alive()
    assert not any(p.alive() for p in graph.processes.values())


def test_reward_node_reanchors_the_target_after_a_world_reset(launch, ros_session):
    """Task c anchors the holed cubes where they start: after a reset the reward node
    must score against the new episode's initial scene, not the old one."""
    from ocm_core.markov import SKILLS
    from ocm_core.planner import optimal_plan
    from ocm_core.task import load_task
    from ocm_interfaces.srv import ComputeReward, RunSkill

    launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
           '-p', 'task:=c')
    launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=c')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    skills = SkillClient(ros_session)
    task = load_task('c')
    first = skills.reset_world(seed=0)
    assert not skills.compute_reward(first.scene).task_complete
    second = skills.reset_world(seed=1)
    assert second.scene.episode == first.scene.episode + 1
    scene = None
    for skill, obj in optimal_plan(task):
        answer = skills.run_skill(SKILLS[skill], task.object_ids[obj])
        assert answer.success, answer.error_msg
        scene = answer.scene
    scored = skills.compute_reward(scene)
    assert scored.success and scored.task_complete, scored
    assert scored.reward == pytest.approx(task.r_final)


def test_ctrl_c_while_a_skill_runs_stops_the_skill_server_cleanly(launch, ros_session):
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.srv import RunSkill

    proc = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=physics',
                  '-p', 'task:=b')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill', timeout_s=60.0)
    from rclpy.action import ActionClient

    client = ActionClient(ros_session.node, ExecuteSkill, '/ocm/execute_skill',
                          callback_group=ros_session.callback_group)
    assert ros_session.wait_until_ready(client, 10.0)
    moving = threading.Event()  # set by the first feedback: the pick moves the arm
    client.send_goal_async(ExecuteSkill.Goal(skill='pick', object_id='yellow_cube'),
                           feedback_callback=lambda _msg: moving.set())
    assert moving.wait(30.0), 'the pick sent no feedback'
    code = proc.stop()  # Ctrl-C while the skill runs
    client.destroy()
    log = proc.output()
    assert code == 0, log
    assert 'Traceback' not in log and 'TypeError' not in log, log
