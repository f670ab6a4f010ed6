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


@pytest.fixture
def abstract_server(ros_domain):
    """An abstract skill server in this process, spun by its own executor (the test can
    hold its arm lock)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from ocm_skills.skill_server_node import SkillServerNode

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = SkillServerNode(context=context, parameter_overrides=[
        Parameter('backend', value='abstract'), Parameter('task', value='b')])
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


def test_a_busy_goal_also_ends_with_the_done_feedback(abstract_server, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import ExecuteSkill

    client = ros_session._client('action', ExecuteSkill, '/ocm/execute_skill')
    assert client.wait_for_server(timeout_sec=30.0)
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
