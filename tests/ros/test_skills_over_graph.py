"""The skills over the node graph (issue 10): skill_server with ``backend:=graph`` beside a
real sim_node and perception_node, each its own process on the test's domain.

Motion crosses the graph (the sim node's trajectory action and suction service), and the
scenes the skill server returns and publishes are the perception node's.
"""
from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest

from harness.processes import wait_for_service, wait_until
from ocm_ros.client import SkillClient, wait_future

pytestmark = pytest.mark.ros

TASK = 'b'
#: A pick's phases in order (ExecuteSkill feedback).
PICK_PHASES = ('lift', 'approach', 'lower', 'descend', 'grasp', 'retreat')
#: The sim node restarted mid-skill must give an error result within this (s): the arm's
#: heartbeat limit (sim_timeout_s, 3 s) plus the answer's way back.
DEAD_SIM_NOTICE_S = 6.0


class Goal:
    """One ExecuteSkill goal in flight: its feedback and its result."""

    def __init__(self, ros_session, skill, object_id=''):
        from ocm_interfaces.action import ExecuteSkill

        self.client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
        assert ros_session.wait_until_ready(self.client, 30.0)
        self.feedback: list[tuple[str, float]] = []
        goal = ExecuteSkill.Goal(skill=skill, object_id=object_id)
        self.handle = wait_future(self.client.send_goal_async(
            goal, feedback_callback=lambda m: self.feedback.append(
                (m.feedback.phase, m.feedback.progress))), 30.0, 'goal')
        assert self.handle.accepted

    def result(self, timeout_s=120.0):
        return wait_future(self.handle.get_result_async(), timeout_s, 'result').result


def _scene(msg):
    from ocm_core.backend import scene_in_task_order
    from ocm_core.task import load_task
    from ocm_ros.msg_conversions import msg_to_scene

    return scene_in_task_order(load_task(TASK), msg_to_scene(msg))


def _start_sim(launch, ros_session, *params):
    from ocm_interfaces.srv import ResetWorld

    args = ['--ros-args', '-p', f'task:={TASK}']
    for param in params:
        args += ['-p', param]
    proc = launch('ocm_sim', 'sim_node', *args)
    wait_for_service(ros_session, ResetWorld, '/ocm/sim/reset_world', timeout_s=90.0)
    return proc


def _latched_scenes(ros_session):
    from ocm_interfaces.msg import SceneState
    from ocm_ros.qos import LATCHED_STATE_QOS

    received = []
    ros_session.node.create_subscription(SceneState, '/ocm/scene', received.append,
                                         LATCHED_STATE_QOS,
                                         callback_group=ros_session.callback_group)
    return received


@pytest.fixture
def graph(launch, ros_session):
    """sim_node, perception_node and skill_server(backend:=graph) on task b, the skill
    server ready (its first scene on /ocm/scene). Returns (start_sim, processes, scenes)."""
    processes = {'sim': _start_sim(launch, ros_session, 'real_time_factor:=0.0')}
    processes['perception'] = launch('ocm_perception', 'perception_node', '--ros-args',
                                     '-p', f'task:={TASK}')
    processes['skills'] = launch('ocm_skills', 'skill_server', '--ros-args', '-p',
                                 'backend:=graph', '-p', f'task:={TASK}')
    scenes = _latched_scenes(ros_session)
    assert wait_until(lambda: scenes, 90.0), ('the graph skill server never published a '
                                              'scene:\n' + processes['skills'].output())
    return (lambda *p: _start_sim(launch, ros_session, *p)), processes, scenes


def test_pick_and_place_over_the_graph_complete_task_b(graph, ros_session):
    from ocm_core.markov import Outcome, scene_reward_terms
    from ocm_core.planner import optimal_plan
    from ocm_core.reward import make_reward_fn
    from ocm_core.task import load_task

    _start_sim, processes, scenes = graph
    task = load_task(TASK)
    skills = SkillClient(ros_session, timeout_s=120.0, processes={
        'skill_server': processes['skills']})
    seed = 11
    first = scenes[0]  # the skill server's own first reset, at start
    reset = skills.reset_world(seed)
    assert reset.success, reset.error_msg
    assert reset.seed == seed
    initial = task.sample_initial_scene(np.random.default_rng(seed))
    got = _scene(reset.scene)
    np.testing.assert_allclose(got.positions, initial.positions, atol=2e-3)
    # The perception node's scene, of the sim's world: a world id and a sequence number
    # that the skill server's own scenes do not carry.
    assert reset.scene.world_id == first.world_id and reset.scene.seq > first.seq
    assert reset.scene.episode == first.episode + 1
    done_at_reset = reset.scene.commands_done

    plan = optimal_plan(task)
    assert [k for k, _ in plan] == [2, 3]  # pick, place
    (_, pick_obj), (_, place_obj) = plan
    pick = Goal(ros_session, 'pick', task.object_ids[pick_obj])
    result = pick.result()
    assert result.success, result.error_msg
    phases = [phase for phase, _ in pick.feedback]
    assert phases[-1] == 'done'
    order = [PICK_PHASES.index(p) for p in phases[:-1]]
    assert order == sorted(order) and {'descend', 'grasp', 'retreat'} <= set(phases), phases
    after_pick = result.scene
    assert after_pick.held_object_id == task.object_ids[pick_obj]
    assert after_pick.gripper_closed
    assert (after_pick.world_id, after_pick.episode) == (reset.scene.world_id,
                                                         reset.scene.episode)
    # Lockstep: the scene reflects the commands the pick sent (several trajectories and
    # a suction switch), not an older one.
    assert after_pick.commands_done >= done_at_reset + 4

    place = skills.execute('place', task.object_ids[place_obj])
    assert place.success, place.error_msg
    final = _scene(place.scene)
    assert place.scene.commands_done > after_pick.commands_done
    assert final.held is None and not final.gripper_closed
    reward_fn = make_reward_fn('ocm', task, task.instantiate_target(initial))
    terms = scene_reward_terms(task, reward_fn, final)
    assert bool(terms.matched[0]), (terms.distances, terms.correlations)
    # What the skill server publishes is that same perception scene.
    assert wait_until(lambda: scenes and scenes[-1].seq == place.scene.seq, 10.0)

    # Impossible requests keep their codes, and move nothing.
    empty = skills.run_skill('place', task.object_ids[pick_obj])
    assert empty.error_code == Outcome.PLACE_WHILE_EMPTY, empty.error_msg
    unknown = skills.run_skill('pick', 'no_such_block')
    assert unknown.error_code == Outcome.UNKNOWN_OBJECT, unknown.error_msg
    assert unknown.scene.commands_done == place.scene.commands_done
    assert processes['skills'].alive()


def test_cancel_and_a_killed_sim_node_give_results_and_a_new_sim_serves(graph, launch,
                                                                          ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_core.markov import Outcome

    start_sim, processes, _scenes = graph
    skills = SkillClient(ros_session, timeout_s=60.0)

    def log():
        return processes['skills'].output()[-4000:]

    # A fresh, real-time sim: a pick lasts seconds, long enough to act in it.
    processes['sim'].stop()
    processes['sim'] = start_sim('real_time_factor:=1.0')
    reset = _reset_until_served(skills, 3)
    first_world = reset.scene.world_id
    # Cancel per goal reaches the trajectory on the sim: CANCELED, mid-motion.
    goal = Goal(ros_session, 'pick', 'yellow_cube')
    assert wait_until(lambda: any(p == 'approach' for p, _ in goal.feedback), 60.0), log()
    wait_future(goal.handle.cancel_goal_async(), 30.0, 'cancel')
    response = wait_future(goal.handle.get_result_async(), 30.0, 'result')
    assert response.status == GoalStatus.STATUS_CANCELED, (response.result, log())
    assert response.result.error_code == Outcome.CANCELED
    assert response.result.scene.commands_done > reset.scene.commands_done
    # kill -9 of the sim node mid-skill.
    goal = Goal(ros_session, 'pick', 'yellow_cube')
    assert wait_until(lambda: any(p == 'approach' for p, _ in goal.feedback), 60.0), log()
    box = {}
    waiter = threading.Thread(target=lambda: box.update(result=goal.result(60.0)))
    waiter.start()
    killed = time.monotonic()
    processes['sim'].signal(signal.SIGKILL)
    # Restarted at once, as a supervisor does: the new sim node offers the same action
    # and topics, but the goal in flight is lost with the old world.
    processes['sim'] = launch('ocm_sim', 'sim_node', '--ros-args', '-p', f'task:={TASK}')
    waiter.join(30.0)
    noticed = time.monotonic() - killed
    assert 'result' in box, log()
    result = box['result']
    assert result.error_code == Outcome.INTERNAL_ERROR and not result.success, (result, log())
    assert 'sim node' in result.error_msg, result.error_msg
    assert noticed < DEAD_SIM_NOTICE_S, (noticed, result.error_msg)
    assert processes['skills'].alive()
    # The new sim node (a new world): a reset through the skill server works again.
    reset = _reset_until_served(skills, 5)
    assert reset.scene.world_id != first_world
    pick = skills.run_skill('pick', 'yellow_cube')
    assert pick.success, (pick.error_msg, log())
    assert pick.scene.world_id == reset.scene.world_id
    assert processes['skills'].alive()


def _reset_until_served(skills, seed, timeout_s=60.0):
    """ResetWorld through the skill server until the sim node it needs was discovered."""
    deadline = time.monotonic() + timeout_s
    while True:
        reply = skills.reset_world(seed)
        if reply.success or time.monotonic() > deadline:
            assert reply.success, reply.error_msg
            return reply
        time.sleep(0.5)


def _fast_graph(launch, ros_session, *perception_args):
    """A flat-out sim node, a perception node (with ``perception_args``) and a graph skill
    server, the server ready. Returns (skill server process, SkillClient)."""
    _start_sim(launch, ros_session, 'real_time_factor:=0.0')
    launch('ocm_perception', 'perception_node', '--ros-args', '-p', f'task:={TASK}',
           *perception_args)
    server = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=graph',
                    '-p', f'task:={TASK}')
    scenes = _latched_scenes(ros_session)
    assert wait_until(lambda: scenes, 90.0), server.output()
    return server, SkillClient(ros_session, timeout_s=60.0)


def _relayed_graph(launch, ros_session):
    """sim, perception and a graph skill server, with the perception node's inputs (the
    camera's detections and the arm state) through a relay in this process, which can
    shift yellow_cube, drop one object's detections, or stop forwarding. Returns (relay,
    perceived scenes, skill client, skill server process), after a reset."""
    from ocm_interfaces.msg import ArmState, ObjectDetections, SceneState
    from ocm_ros.qos import LATCHED_STATE_QOS, SENSOR_DATA_QOS
    from ocm_skills.graph_backend import PERCEPTION_SCENE_TOPIC

    relay = {'drop': None, 'forward': True, 'shift': 0.0}
    node, group = ros_session.node, ros_session.callback_group
    detections_out = node.create_publisher(ObjectDetections, '/relay/detections',
                                           SENSOR_DATA_QOS)
    arm_out = node.create_publisher(ArmState, '/relay/arm_state', SENSOR_DATA_QOS)

    def on_detections(msg):
        if not relay['forward']:
            return
        for k, object_id in enumerate(msg.ids):
            if object_id == 'yellow_cube':
                msg.poses[k].position.x += relay['shift']
        if relay['drop'] in msg.ids:
            keep = [k for k, i in enumerate(msg.ids) if i != relay['drop']]
            msg.ids = [msg.ids[k] for k in keep]
            msg.poses = [msg.poses[k] for k in keep]
        detections_out.publish(msg)

    def on_arm(msg):
        if relay['forward']:
            arm_out.publish(msg)
    node.create_subscription(ObjectDetections, '/ocm/camera/detections', on_detections,
                             SENSOR_DATA_QOS, callback_group=group)
    node.create_subscription(ArmState, '/ocm/arm/state', on_arm, SENSOR_DATA_QOS,
                             callback_group=group)
    server, skills = _fast_graph(launch, ros_session,
                                 '-r', 'ocm/camera/detections:=/relay/detections',
                                 '-r', 'ocm/arm/state:=/relay/arm_state')
    assert skills.reset_world(3).success
    perceived = []
    node.create_subscription(SceneState, PERCEPTION_SCENE_TOPIC, perceived.append,
                             LATCHED_STATE_QOS, callback_group=group)
    # The latched scene first: on a loaded machine it came after the test had already
    # shifted the camera, and the shift was never seen as a change.
    assert wait_until(lambda: perceived, 30.0), 'no perception scene after the reset'
    return relay, perceived, skills, server


#: The test's subscription and the skill server's get the same perception message
#: independently: a skill sent the moment the test sees it can reach a server that has not
#: (a run here once placed on the scene before the stale one, which then never confirmed it).
SERVER_SEES_IT_S = 1.0


def test_graph_skills_are_refused_while_perception_misses_an_object_or_is_stale(
        launch, ros_session):
    """The perception node reports missing objects (last pose kept) and stale data; the
    graph skill server used to plan on those old poses. Now every skill but arm_init is
    refused with INTERNAL_ERROR and the reason, and skills run again once the camera sees
    everything."""
    from ocm_core.markov import Outcome

    relay, perceived, skills, server = _relayed_graph(launch, ros_session)
    relay['drop'] = 'yellow_cube'
    assert wait_until(lambda: perceived and 'yellow_cube' in perceived[-1].missing_object_ids,
                      30.0)
    time.sleep(SERVER_SEES_IT_S)
    refused = skills.run_skill('pick', 'red_cube')
    assert refused.error_code == Outcome.INTERNAL_ERROR, refused.error_msg
    assert 'does not see' in refused.error_msg and 'yellow_cube' in refused.error_msg
    assert skills.run_skill('arm_init', '').success  # needs no object pose
    relay['drop'] = None
    picked = skills.run_skill('pick', 'yellow_cube')
    assert picked.success, picked.error_msg

    relay['forward'] = False  # the camera and arm state fall silent for perception
    assert wait_until(lambda: perceived[-1].stale, 30.0)
    time.sleep(SERVER_SEES_IT_S)
    stale = skills.run_skill('place', 'red_cube')
    assert stale.error_code == Outcome.INTERNAL_ERROR, stale.error_msg
    assert 'stale' in stale.error_msg
    relay['forward'] = True
    placed = skills.run_skill('place', 'red_cube')
    assert placed.success, placed.error_msg
    assert 'Traceback' not in server.output()


def test_a_reset_fails_while_perception_does_not_confirm_the_new_scene(launch,
                                                                        ros_session):
    """An episode starts only on poses the camera confirms: a reset whose new scene misses
    an object fails with the reason (an object never seen in the episode has no pose, so
    perception publishes no scene of it at all); no skill then runs on the old episode's
    scene; and a reset succeeds once the camera sees everything again."""
    from ocm_core.markov import Outcome

    relay, perceived, skills, server = _relayed_graph(launch, ros_session)
    relay['drop'] = 'yellow_cube'
    assert wait_until(lambda: perceived and 'yellow_cube' in perceived[-1].missing_object_ids,
                      30.0)
    refused = skills.reset_world(5)
    assert not refused.success
    assert 'no perception scene' in refused.error_msg, refused.error_msg
    pick = skills.run_skill('pick', 'red_cube')
    assert pick.error_code == Outcome.INTERNAL_ERROR, pick.error_msg
    assert not pick.scene.objects  # no scene of that episode was ever confirmed
    relay['drop'] = None
    again = skills.reset_world(5)
    assert again.success, again.error_msg
    assert skills.run_skill('pick', 'red_cube').success
    assert 'Traceback' not in server.output()


def test_an_env_step_whose_scene_perception_does_not_confirm_is_lost(launch, ros_session):
    """RosBackend: a result scene that misses objects holds poses the camera did not
    confirm; it used to become the env's observation and reward. Now the step comes back
    as INTERNAL_ERROR (the learner's lost step) with the reason."""
    from ocm_learner.envs import ManipulationEnv
    from ocm_ros.ros_backend import RosBackend

    relay, perceived, skills, _server = _relayed_graph(launch, ros_session)
    env = ManipulationEnv(TASK, backend=RosBackend(TASK, skills))
    env.reset(seed=4)
    relay['drop'] = 'yellow_cube'
    assert wait_until(lambda: perceived and 'yellow_cube' in perceived[-1].missing_object_ids,
                      30.0)
    _obs, _reward, _terminated, _truncated, info = env.step(np.array([0, 0]))  # arm_init
    assert info['outcome_name'] == 'INTERNAL_ERROR', info
    assert 'not confirmed by perception' in info['message'], info['message']
    assert 'yellow_cube' in info['message']


def test_a_skill_after_the_camera_recovers_plans_on_the_poses_it_confirms(launch,
                                                                         ros_session):
    """Regression (review): a command that ended while an object was unseen left its
    last, unconfirmed pose in the skill server's scene; once the camera saw it again the
    refusal cleared, and the next skill planned on the old pose (a pick 6 cm off: no
    vacuum seal). The skill server now takes the newest whole scene of the arm's state
    before it plans."""
    relay, perceived, skills, _server = _relayed_graph(launch, ros_session)
    relay['shift'] = 0.06  # the camera last saw yellow_cube 6 cm off ...
    assert wait_until(lambda: perceived and np.linalg.norm(
        _yellow(perceived[-1]) - _yellow(perceived[0])) > 0.05, 30.0)
    relay['drop'] = 'yellow_cube'  # ... then lost it
    assert wait_until(lambda: 'yellow_cube' in perceived[-1].missing_object_ids, 30.0)
    assert skills.run_skill('arm_init', '').success  # its scene keeps the old pose
    relay['shift'], relay['drop'] = 0.0, None  # seen again, where it really is
    assert wait_until(lambda: not perceived[-1].missing_object_ids
                      and not perceived[-1].stale, 30.0)
    picked = skills.run_skill('pick', 'yellow_cube')
    assert picked.success, picked.error_msg


def _yellow(msg) -> np.ndarray:
    """yellow_cube's position in a perception scene."""
    return [np.array([o.pose.position.x, o.pose.position.y, o.pose.position.z])
            for o in msg.objects if o.id == 'yellow_cube'][0]


def test_an_env_resets_a_graph_whose_perception_adds_noise(launch, ros_session):
    """RosBackend over a graph skill server: the scene is the perception node's noisy one,
    so its positions are not compared with the sample (the skill server compared the sim
    node's true placement itself). The check used to read the skill server's own
    ``pose_noise_std`` (0 on the graph backend) and refuse every reset."""
    from ocm_learner.envs import ManipulationEnv
    from ocm_ros.ros_backend import RosBackend

    _server, skills = _fast_graph(launch, ros_session, '-p', 'position_noise_std:=0.01')
    env = ManipulationEnv(TASK, backend=RosBackend(TASK, skills))
    env.reset(seed=4)
    assert np.isnan(env.backend.pose_noise_std)  # the perception node's: unknown here
    sampled = env.task.sample_initial_scene(np.random.default_rng(4))
    offset = np.abs(env.backend.scene.positions - sampled.positions).max()
    assert 1e-3 < offset < 0.1  # noisy, but the same placement
    _obs, _reward, _terminated, _truncated, info = env.step(np.array([2, 1]))  # pick yellow
    assert info['skill'] == 'pick' and info['outcome_name'] == 'SUCCESS', info


def test_the_graph_skill_server_waits_for_its_peers_in_any_start_order(launch, ros_session):
    """Started alone, it serves at once (errors that say why), reports what it waits for,
    becomes ready once the sim and perception nodes come, and stops cleanly."""
    from ocm_core.markov import Outcome
    from ocm_interfaces.srv import RunSkill

    server = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=graph',
                    '-p', f'task:={TASK}')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill', timeout_s=90.0)
    skills = SkillClient(ros_session, timeout_s=30.0)
    early = skills.run_skill('pick', 'yellow_cube')
    assert early.error_code == Outcome.INTERNAL_ERROR and 'no scene yet' in early.error_msg
    failed = skills.reset_world(1)
    assert not failed.success and 'not available' in failed.error_msg, failed.error_msg
    assert wait_until(lambda: 'first reset not done yet' in server.output(), 30.0)
    scenes = _latched_scenes(ros_session)
    _start_sim(launch, ros_session)
    launch('ocm_perception', 'perception_node', '--ros-args', '-p', f'task:={TASK}')
    assert wait_until(lambda: scenes, 90.0), server.output()
    # The scene goes out before the line is logged, and the log reaches us through a pipe.
    assert wait_until(lambda: 'skill server ready' in server.output(), 10.0), server.output()
    assert scenes[0].world_id and not scenes[0].stale
    wall0 = time.monotonic()
    assert server.stop() == 0, server.output()
    assert time.monotonic() - wall0 < 5.0


# -- RosArm on its own, against a real sim node -------------------------------------------
@pytest.fixture
def ros_arm(launch, ros_session, ros_domain):
    """A RosArm (own context on the test's domain) beside a real-time sim node."""
    import rclpy
    from rclpy.context import Context

    from ocm_skills.ros_arm import RosArm

    sim = _start_sim(launch, ros_session, 'real_time_factor:=1.0')
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    arm = RosArm(context, heartbeat_timeout_s=3.0)
    try:
        yield arm, sim
    finally:
        arm.close()
        context.try_shutdown()


def _line(arm, goal, speed=0.1):
    """A straight TCP line from where the arm is to ``goal`` (IK every 1 cm), timed."""
    from ocm_core import cell
    from ocm_sim import ur5_description as ur5
    from ocm_skills.ik import IKSolver
    from ocm_skills.trajectory import time_path

    ik = IKSolver()
    try:
        start, _ = arm.tcp_pose()
        n = max(1, int(np.ceil(np.linalg.norm(goal - start) / 0.01)))
        qs, xs = [arm.joint_positions()], [start]
        for i in range(1, n + 1):
            x = start + (goal - start) * i / n
            res = ik.solve(x, np.array(cell.EE_DOWN_QUATERNION), qs[-1])
            assert res.success, res.message
            qs.append(res.q)
            xs.append(x)
        return time_path(np.array(qs), ur5.JOINT_VELOCITY_LIMITS * 0.6, np.full(6, 4.0),
                         tcp_points=np.array(xs), max_tcp_speed=speed)
    finally:
        ik.close()


def test_ros_arm_lockstep_guarded_descent_deadline_cancel_and_wait(ros_arm):
    from ocm_core.backend import CancelFlag
    from ocm_core.task import load_task
    from ocm_skills.arm_interface import ExecutionStatus

    arm, _sim = ros_arm
    reply = arm.reset_world(2)
    assert reply.success
    world_id, episode, count = arm.world_key
    assert (world_id, episode, count) == (reply.scene.world_id, reply.scene.episode,
                                          reply.scene.commands_done)
    state = arm.state
    assert (state.world_id, state.episode, state.commands_done) == arm.world_key
    task = load_task(TASK)
    scene = _scene(reply.scene)
    k = task.object_ids.index('yellow_cube')
    top = scene.top(k)
    above = np.array([*scene.positions[k, :2], top + 0.04])

    # A move: DONE, and the state read afterwards is the one after that command.
    t0 = arm.now()
    result = arm.execute_trajectory(_line(arm, above, speed=0.25))
    assert result.status is ExecutionStatus.DONE, result
    assert arm.state.commands_done == count + 1
    np.testing.assert_allclose(arm.tcp_pose()[0], above, atol=2e-3)
    assert arm.now() >= t0 + result.duration - 1e-6

    # A guarded descent aimed 2 cm into the block stops on contact, at its top face.
    into = np.array([*above[:2], top - 0.02])
    result = arm.execute_guarded(_line(arm, into, speed=0.05))
    assert result.status is ExecutionStatus.CONTACT, result
    assert abs(arm.tcp_pose()[0][2] - top) < 4e-3, (arm.tcp_pose()[0], top)
    assert arm.state.commands_done == count + 2

    # Suction: one command; the seal shows in the state after it, not "some time later".
    arm.set_gripper(True)
    assert arm.state.commands_done == count + 3
    assert arm.gripper_on() and arm.grasp_detected()

    # wait(): a hold trajectory of that much sim time.
    t0 = arm.now()
    arm.wait(0.3)
    assert arm.now() - t0 >= 0.3 - 1e-6
    assert arm.state.commands_done == count + 4

    # A deadline cuts the motion: TIMEOUT, near the deadline in sim time.
    lift = np.array([*above[:2], top + 0.2])
    t0 = arm.now()
    result = arm.execute_trajectory(_line(arm, lift, speed=0.05), deadline=t0 + 0.5)
    assert result.status is ExecutionStatus.TIMEOUT, result
    assert 0.4 <= arm.now() - t0 <= 1.2, arm.now() - t0

    # A cancel flag cancels the goal mid-motion (real-time sim: the lift lasts ~3 s).
    cancel = CancelFlag()
    trajectory = _line(arm, lift, speed=0.05)  # before the clock: its IK is not the arm's
    threading.Timer(0.5, cancel.cancel).start()
    wall0 = time.monotonic()
    result = arm.execute_trajectory(trajectory, cancel=cancel)
    assert result.status is ExecutionStatus.CANCELED, result
    assert time.monotonic() - wall0 < 2.5
    assert arm.grasp_detected()  # still holding: a cancel stops, it does not drop


def test_ros_arm_without_a_sim_fails_fast_with_a_reason(ros_domain):
    import rclpy
    from rclpy.context import Context

    from ocm_skills.ros_arm import ArmConnectionError, RosArm

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    arm = RosArm(context, server_wait_s=1.0)
    try:
        wall0 = time.monotonic()
        with pytest.raises(ArmConnectionError, match='not available'):
            arm.reset_world(0)
        with pytest.raises(ArmConnectionError, match='reset the world first'):
            arm.joint_positions()
        assert time.monotonic() - wall0 < 5.0
    finally:
        arm.close()
        context.try_shutdown()


def test_after_a_silent_sim_no_skill_runs_on_the_old_scene_until_a_reset(graph, ros_session):
    """Regression (review of issue 10): a sim node that falls silent mid-skill (SIGSTOP:
    alive, but no arm state for longer than sim_timeout_s) gives INTERNAL_ERROR. The skill
    server used to keep its old scene and lockstep count, so the next skill planned on a
    stale scene and took an arm state from before its own command; now every skill is
    refused until a reset, and after the reset skills run again."""
    import os

    from ocm_core.markov import Outcome
    from ocm_core.task import load_task

    _start_sim, processes, _scenes = graph
    task = load_task(TASK)
    skills = SkillClient(ros_session, timeout_s=120.0)
    assert skills.reset_world(5).success
    pick = Goal(ros_session, 'pick', task.object_ids[1])
    assert wait_until(lambda: pick.feedback, 30.0)
    sim_pid = processes['sim'].popen.pid
    os.kill(sim_pid, signal.SIGSTOP)
    try:
        result = pick.result(60.0)
    finally:
        os.kill(sim_pid, signal.SIGCONT)
    assert result.error_code == Outcome.INTERNAL_ERROR, result.error_msg
    later = skills.run_skill('arm_init', '')
    assert later.error_code == Outcome.INTERNAL_ERROR, later.error_msg
    assert 'reset' in later.error_msg
    assert wait_until(lambda: skills.reset_world(6).success, 30.0, period_s=1.0)
    again = skills.run_skill('arm_init', '')
    assert again.success, again.error_msg
