"""`ocm_ros.ros_backend.RosBackend` under `ManipulationEnv`, and the skill server's
feedback contract (review of issue 9).

A reset over ROS must make the skill server place the very scene the env anchors its
target to: an unseeded reset or a given scene is refused before the server is asked, and
a server with perception noise (whose reported scene is the noisy one) still resets.
"""
from __future__ import annotations

import threading

import numpy as np
import pytest

from harness.processes import wait_for_service
from ocm_ros.client import SkillClient, wait_future

pytestmark = pytest.mark.ros


def _start(launch, ros_session, backend='abstract', *params):
    from ocm_interfaces.srv import RunSkill

    args = ['--ros-args', '-p', f'backend:={backend}', '-p', 'task:=b']
    for param in params:
        args += ['-p', param]
    proc = launch('ocm_skills', 'skill_server', *args)
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill', timeout_s=60.0)
    return proc


def _env(ros_session):
    from ocm_learner.envs import ManipulationEnv
    from ocm_ros.ros_backend import RosBackend

    skills = SkillClient(ros_session, timeout_s=60.0)
    return ManipulationEnv('b', backend=RosBackend('b', skills)), skills


def test_unseeded_and_given_scene_resets_are_refused_before_the_server_is_asked(
        launch, ros_session):
    _start(launch, ros_session)
    env, skills = _env(ros_session)
    before = skills.reset_world(seed=7).scene.episode
    with pytest.raises(ValueError, match='needs an episode seed'):
        env.reset()
    given = env.task.sample_initial_scene(np.random.default_rng(123))
    with pytest.raises(ValueError, match='given scene'):
        env.reset(seed=3, options={'scene': given})
    with pytest.raises(ValueError):
        env.reset(options={'scene': given})
    # None of them reached the server: the next reset is the next episode.
    assert skills.reset_world(seed=7).scene.episode == before + 1
    # A seeded reset works, and the target is anchored to the scene the server placed.
    obs, _info = env.reset(seed=3)
    served = env.backend.scene
    sampled = env.task.sample_initial_scene(np.random.default_rng(3))
    assert np.abs(served.positions - sampled.positions).max() < 1e-3
    assert np.allclose(env.target.poses, env.task.instantiate_target(sampled).poses)
    assert obs.shape == served.observation().shape


def test_a_server_with_pose_noise_still_resets(launch, ros_session):
    """The reported scene is the noisy one: positions cannot match the sampled scene to
    1 mm, so they are not compared; the seed and the objects still are."""
    _start(launch, ros_session, 'physics', 'pose_noise_std:=0.01')
    env, _skills = _env(ros_session)
    env.reset(seed=4)
    assert env.backend.pose_noise_std == pytest.approx(0.01)
    sampled = env.task.sample_initial_scene(np.random.default_rng(4))
    offset = np.abs(env.backend.scene.positions - sampled.positions).max()
    assert 1e-3 < offset < 0.1  # noisy, but the same placement
    _obs, _reward, _terminated, _truncated, info = env.step(np.array([2, 1]))  # pick yellow
    assert info['skill'] == 'pick'


def _in_process_server(ros_domain, backend: str):
    """A skill server in this process, spun by its own executor (the test can hold its
    arm lock). A generator: yields the node, then stops it."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from ocm_skills.skill_server_node import SkillServerNode

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = SkillServerNode(context=context, parameter_overrides=[
        Parameter('backend', value=backend), Parameter('task', value='b')])
    executor = MultiThreadedExecutor(num_threads=3, context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        node.stop()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        context.try_shutdown()
        thread.join(5.0)


@pytest.fixture
def abstract_server(ros_domain):
    yield from _in_process_server(ros_domain, 'abstract')


@pytest.fixture
def graph_server_without_peers(ros_domain):
    """A graph skill server with no sim node: it knows no scene, so every answer carries
    an empty one (as after its sim node died)."""
    yield from _in_process_server(ros_domain, 'graph')


def test_a_busy_goal_also_ends_with_the_done_feedback(abstract_server, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
    assert ros_session.wait_until_ready(client, 30.0)
    feedback: list = []
    got_done = threading.Event()

    def on_feedback(message) -> None:
        feedback.append((message.feedback.phase, message.feedback.progress))
        if message.feedback.phase == 'done':
            got_done.set()

    assert abstract_server._arm_lock.acquire(timeout=10.0)  # the arm is taken
    try:
        handle = wait_future(client.send_goal_async(
            ExecuteSkill.Goal(skill='pick', object_id='yellow_cube'),
            feedback_callback=on_feedback), 30.0, 'goal')
        response = wait_future(handle.get_result_async(), 30.0, 'result')
    finally:
        abstract_server._arm_lock.release()
    assert response.status == GoalStatus.STATUS_ABORTED
    assert response.result.error_code == ExecuteSkill.Result.BUSY
    assert got_done.wait(10.0), f'the BUSY goal sent no done feedback: {feedback}'
    assert feedback == [('done', 1.0)]


def test_a_busy_answer_with_an_empty_scene_keeps_the_env_scene(graph_server_without_peers,
                                                              ros_session):
    """A failed answer without a scene (BUSY here; CANCELED and refusals take the same
    path) is a failed skill on the scene the env had, not a crash on converting an empty
    scene (the killed-sim case of commit 1394613 covered INTERNAL_ERROR only)."""
    from ocm_core.markov import Outcome
    from ocm_ros.ros_backend import RosBackend

    skills = SkillClient(ros_session, timeout_s=30.0)
    backend = RosBackend('b', skills, pose_noise_std=float('nan'))
    before = backend.task.sample_initial_scene(np.random.default_rng(0))
    backend.scene = before
    assert graph_server_without_peers._arm_lock.acquire(timeout=10.0)  # the arm is taken
    try:
        result = backend.execute('pick', 'yellow_cube')
    finally:
        graph_server_without_peers._arm_lock.release()
    assert result.outcome is Outcome.BUSY, result
    assert 'no scene in the result' in result.message
    assert backend.result_msg is not None and not backend.result_msg.scene.objects
    assert backend.scene is before


@pytest.fixture
def parameter_node(ros_domain):
    """A real node in this process whose only parameters are the given ones (a skill
    server of another make: no ``backend`` parameter). ``make(name, **params)``."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    made = []

    def make(name: str, **params):
        context = Context()
        rclpy.init(context=context, domain_id=ros_domain)
        node = Node(name, context=context)
        for key, value in params.items():
            node.declare_parameter(key, value)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        thread = threading.Thread(target=executor.spin, daemon=True)
        thread.start()
        made.append((context, executor, node, thread))
        return node

    yield make
    for context, executor, node, thread in made:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        context.try_shutdown()
        thread.join(5.0)


def test_the_pose_noise_of_a_server_without_a_backend_parameter_is_read(parameter_node,
                                                                       ros_session):
    """GetParameters answers nothing when one asked name is undeclared: asking for
    backend and pose_noise_std in one call broke on a server without ``backend``."""
    from ocm_ros.ros_backend import RosBackend

    parameter_node('other_skill_server', pose_noise_std=0.004)
    parameter_node('graph_skill_server', backend='graph', pose_noise_std=0.0)
    parameter_node('silent_skill_server')
    skills = SkillClient(ros_session, timeout_s=10.0)
    other = RosBackend('b', skills, server_node='/other_skill_server')
    assert other.server_pose_noise_std() == pytest.approx(0.004)
    graph = RosBackend('b', skills, server_node='/graph_skill_server')
    assert np.isnan(graph.server_pose_noise_std())  # the perception node's scenes
    silent = RosBackend('b', skills, server_node='/silent_skill_server')
    with pytest.raises(RuntimeError, match='gave no pose_noise_std'):
        silent.server_pose_noise_std()


@pytest.mark.parametrize('skill_call', ['auto', 'action'])
def test_the_reward_request_goes_out_with_the_result_and_only_for_the_episode_s_world(
        launch, ros_session, skill_call):
    """`RosManipulationEnv` sends a step's ComputeReward as the skill's answer comes in
    (a RunSkill response on this abstract server with 'auto', a goal's result with
    'action'; `RosBackend.on_result_scene`) and waits for it in `score`: one request per step,
    for the very scene the env took, with the reward node's value as the step's reward.
    A result of another world or reset is not sent: the step is lost as before
    (WorldChangedError), and the reward node never sees that scene."""
    from ocm_interfaces.srv import ComputeReward
    from ocm_learner.learner_node import RosManipulationEnv, WorldChangedError
    from ocm_ros.ros_backend import RosBackend

    _start(launch, ros_session)
    launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward', timeout_s=60.0)
    skills = SkillClient(ros_session, timeout_s=60.0, goals_via_services=True)
    env = RosManipulationEnv('b', RosBackend('b', skills, skill_call=skill_call), skills)
    sent = []
    start = skills.start_compute_reward

    def recording(scene):
        sent.append(scene)
        return start(scene)

    skills.start_compute_reward = recording
    env.reset(seed=11)
    for action in ([1, 1], [2, 1], [3, 0]):  # move, pick, place: task b's plan
        _obs, reward, terminated, _truncated, info = env.step(np.array(action))
        assert sent[-1] is env.backend.scene_msg and env._early_reward is None
        assert reward == info['reward_node'] + info['penalty']
    assert len(sent) == 3 and terminated and info['success']

    env.reset(seed=12)
    before = len(sent)
    env.backend.reset_msg.episode += 1  # as if another client had reset the world
    with pytest.raises(WorldChangedError):
        env.step(np.array([1, 1]))
    assert len(sent) == before


def test_a_reward_node_gone_before_the_step_is_noticed_in_one_wait_and_no_request_is_kept(
        launch, ros_session):
    """Regression: the early reward request waited up to wait_s (5 s) for a reward node
    that had left, swallowed the failure, and `score` then waited 5 s more: 10 s to
    notice, against the 5 s of the issue. Now it goes out only to a reward node that is
    there, and the step fails after the one wait of `score`. An early request that no
    score takes (a reset after a step's result) is cancelled, not left pending."""
    import signal
    import time

    from ocm_interfaces.srv import ComputeReward
    from ocm_learner.learner_node import RosManipulationEnv
    from ocm_ros.client import RosCallError
    from ocm_ros.ros_backend import RosBackend

    _start(launch, ros_session)
    reward = launch('ocm_learner', 'reward_node', '--ros-args', '-p', 'task:=b')
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward', timeout_s=60.0)
    skills = SkillClient(ros_session, timeout_s=60.0, goals_via_services=True)
    env = RosManipulationEnv('b', RosBackend('b', skills), skills)
    client = ros_session._client('service', ComputeReward, '/ocm/compute_reward')

    env.reset(seed=21)
    env.backend.execute('move', 'yellow_cube')  # a result that no score takes
    early = env._early_reward
    assert early is not None and early[0] is env.backend.scene_msg
    env.reset(seed=22)
    assert env._early_reward is None
    assert early[1]._future.done() or early[1]._future.cancelled()
    assert early[1]._future not in client._pending_requests.values()

    reward.signal(signal.SIGKILL)
    deadline = time.monotonic() + 30.0
    while client.service_is_ready() and time.monotonic() < deadline:
        time.sleep(0.05)  # the reward node has left the graph (the 2 s DDS lease)
    assert not client.service_is_ready()
    t0 = time.monotonic()
    with pytest.raises(RosCallError):
        env.step(np.array([1, 1]))
    assert time.monotonic() - t0 < 8.0  # one wait of 5 s, not two
    assert env._early_reward is None and not client._pending_requests


class _CountingSkills(SkillClient):
    """A real SkillClient that counts the interface each skill went through."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls = {'execute': 0, 'run_skill': 0}

    def execute(self, *args, **kwargs):
        self.calls['execute'] += 1
        return super().execute(*args, **kwargs)

    def run_skill(self, *args, **kwargs):
        self.calls['run_skill'] += 1
        return super().run_skill(*args, **kwargs)


def test_auto_skill_call_takes_run_skill_on_an_abstract_server_with_the_goal_s_answers(
        launch, ros_session):
    """On an abstract skill server 'auto' runs each skill as one RunSkill call (one round
    trip instead of the goal's two); the episode is the one the action gives, outcome
    for outcome and scene for scene. A skill with feedback still goes as a goal."""
    from ocm_learner.envs import ManipulationEnv
    from ocm_ros.ros_backend import RosBackend

    _start(launch, ros_session)
    skills = _CountingSkills(ros_session, timeout_s=60.0, goals_via_services=True)
    episodes = {}
    for skill_call in ('auto', 'action'):
        backend = RosBackend('b', skills, skill_call=skill_call)
        env = ManipulationEnv('b', backend=backend)
        before = dict(skills.calls)
        env.reset(seed=31)
        steps = []
        # move, pick, pick while holding (PICK_WHILE_HOLDING), place, pick again
        for action in ([1, 1], [2, 1], [2, 0], [3, 0], [2, 1]):
            _obs, reward, terminated, truncated, info = env.step(np.array(action))
            steps.append((info['outcome_name'], round(float(reward), 9),
                          backend.scene.positions.round(6).tolist(), backend.scene.held))
            if terminated or truncated:
                break
        used = {k: skills.calls[k] - before[k] for k in skills.calls}
        episodes[skill_call] = steps
        if skill_call == 'auto':
            assert backend.skill_call == 'service'
            assert used == {'execute': 0, 'run_skill': len(steps)}
            phases = []
            backend.execute('arm_init', None, feedback=lambda phase, _p, seen=phases:
                            seen.append(phase))
            assert phases and phases[-1] == 'done'  # the goal's feedback
            assert skills.calls['execute'] == 1
        else:
            assert backend.skill_call == 'action'
            assert used == {'execute': len(steps), 'run_skill': 0}
    assert episodes['auto'] == episodes['action']
    assert len(episodes['auto']) >= 4 and episodes['auto'][2][0] == 'PICK_WHILE_HOLDING'


def test_auto_skill_call_keeps_goals_on_a_server_of_another_backend(parameter_node,
                                                                  ros_session):
    """'auto' takes RunSkill only from a server that says it is abstract: a physics or
    graph server, or one without a ``backend`` parameter, gets goals (feedback, cancel).
    A skill_call that is not one of the three is refused."""
    from ocm_ros.ros_backend import RosBackend

    parameter_node('physics_skill_server', backend='physics')
    parameter_node('abstract_skill_server', backend='abstract')
    parameter_node('plain_skill_server')
    skills = SkillClient(ros_session, timeout_s=10.0)
    for node, backend_parameter, call in (('physics', 'physics', 'action'),
                                          ('abstract', 'abstract', 'service'),
                                          ('plain', None, 'action')):
        backend = RosBackend('b', skills, server_node=f'/{node}_skill_server')
        assert backend.server_backend() == backend_parameter
        assert backend.resolve_skill_call() == call and backend.skill_call == call
    fixed = RosBackend('b', skills, server_node='/abstract_skill_server', skill_call='action')
    assert fixed.resolve_skill_call() == 'action'  # asked for: never overridden
    # No parameter service to ask (another make of server): goals, not an error.
    absent = RosBackend('b', skills, server_node='/absent_skill_server')
    assert absent.resolve_skill_call() == 'action'
    with pytest.raises(ValueError, match='skill_call must be one of'):
        RosBackend('b', skills, skill_call='topic')


def test_auto_skill_call_is_decided_again_for_a_restarted_server(launch, ros_session):
    """'auto' belongs to the server world it was decided for: a skill server restarted
    on the physics backend (a new world id) gets goals again, whose cancel on a client
    timeout a RunSkill call cannot give."""
    from ocm_interfaces.srv import ResetWorld
    from ocm_learner.envs import ManipulationEnv
    from ocm_ros.ros_backend import RosBackend

    server = _start(launch, ros_session)
    skills = _CountingSkills(ros_session, timeout_s=120.0, goals_via_services=True)
    backend = RosBackend('b', skills)
    env = ManipulationEnv('b', backend=backend)
    env.reset(seed=41)
    first_world = backend.reset_msg.world_id
    assert backend.skill_call == 'service'
    server.stop()
    _start(launch, ros_session, 'physics')
    wait_for_service(ros_session, ResetWorld, '/ocm/reset_world', timeout_s=60.0)
    env.reset(seed=42)
    assert backend.reset_msg.world_id != first_world
    assert backend.skill_call == 'action'
    env.step(np.array([0, 0]))  # arm_init, as a goal on the UR5
    assert skills.calls == {'execute': 1, 'run_skill': 0}
