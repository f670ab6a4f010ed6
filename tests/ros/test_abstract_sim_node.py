"""``sim_node backend:=abstract``: the abstract model's world behind the sim node (issue 10).

Its contract on its own over real DDS (reset, transitions, the state it publishes, bad
requests), and the skill server's ``graph_abstract`` backend on top of it through a real
perception node. Training over that graph is compared with in-process training in
tests/ros/test_learner_node.py.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from harness.processes import wait_for_service, wait_until

pytestmark = pytest.mark.ros

NS = '/ocm'
TASK = 'b'


@pytest.fixture
def abstract_sim(launch, ros_session):
    from ocm_interfaces.srv import ResetWorld

    proc = launch('ocm_sim', 'sim_node', '--ros-args', '-p', f'task:={TASK}',
                  '-p', 'backend:=abstract')
    wait_for_service(ros_session, ResetWorld, f'{NS}/sim/reset_world')
    return proc


def _reset(session, seed: int):
    from ocm_interfaces.srv import ResetWorld

    return session.call_service(ResetWorld, f'{NS}/sim/reset_world', ResetWorld.Request(seed=seed))


def _transition(session, skill: str, object_id: str = '', timeout_s: float = 0.0):
    from ocm_interfaces.srv import RunSkill

    return session.call_service(RunSkill, f'{NS}/sim/run_skill', RunSkill.Request(
        skill=skill, object_id=object_id, timeout_s=timeout_s))


def _arm_states(session):
    from ocm_interfaces.msg import ArmState
    from ocm_ros.qos import SENSOR_DATA_QOS

    states = []
    session.node.create_subscription(ArmState, f'{NS}/arm/state', states.append,
                                     SENSOR_DATA_QOS, callback_group=session.callback_group)
    return states


def test_the_abstract_world_applies_the_model_s_transitions_and_publishes_its_state(
        abstract_sim, ros_session):
    """Reset places the task's sample of the seed; each transition is the in-process
    abstract backend's (same outcomes, same scenes); every answered request counts one
    command, and the arm state after it goes out at once; no trajectory or suction."""
    from ocm_core.backend import AbstractBackend
    from ocm_core.markov import SKILLS
    from ocm_core.planner import optimal_plan
    from ocm_core.task import load_task
    from ocm_ros.msg_conversions import msg_to_scene

    task = load_task(TASK)
    states = _arm_states(ros_session)
    reply = _reset(ros_session, 7)
    assert reply.success, reply.error_msg
    truth = task.sample_initial_scene(np.random.default_rng(7))
    np.testing.assert_array_equal(msg_to_scene(reply.scene).positions, truth.positions)
    model = AbstractBackend(task)
    model.reset(truth)
    # A failure first (place with nothing held), then the optimal plan.
    plan = [('place', task.object_ids[0])] + [
        (SKILLS[skill], task.object_ids[obj]) for skill, obj in optimal_plan(task)]
    count = reply.scene.commands_done
    for skill, oid in plan:
        got = _transition(ros_session, skill, oid)
        want = model.execute(skill, oid)
        count += 1
        assert (got.error_code, got.success) == (int(want.outcome), want.success), got.error_msg
        assert got.scene.commands_done == count
        np.testing.assert_array_equal(msg_to_scene(got.scene).positions, model.scene.positions)
        assert got.scene.held_object_id == ('' if model.scene.held is None
                                            else task.object_ids[model.scene.held])
        assert got.duration_s == 0.0
    assert reply.scene.world_id and got.scene.world_id == reply.scene.world_id
    # Every command's state goes out at once (the 15 Hz tick alone would skip counts: the
    # transitions above take milliseconds each).
    wanted = set(range(reply.scene.commands_done + 1, count + 1))
    assert wait_until(lambda: wanted <= {s.commands_done for s in list(states)}, 10.0), \
        sorted({s.commands_done for s in states})
    last = next(s for s in states if s.commands_done == count)
    assert list(last.joint_names) == [] and list(last.joint_positions) == []
    assert last.suction_on == (model.scene.held is not None)
    names = dict(ros_session.node.get_service_names_and_types())
    assert f'{NS}/sim/run_skill' in names
    assert f'{NS}/arm/set_suction' not in names
    assert not any(n.startswith(f'{NS}/arm/follow_joint_trajectory') for n in names)
    assert ros_session.node.count_publishers('/clock') == 0  # the model has no time


def test_markers_go_out_after_a_command_only_when_an_object_moved(abstract_sim, ros_session):
    """A reset always sends the markers; after a command they go out again only when an
    object moved (a move of the empty arm sends none, a pick lifts the object: markers
    with its new pose). Regression: every command built and sent them (0.4 ms each)."""
    from visualization_msgs.msg import MarkerArray

    from ocm_core.task import load_task
    from ocm_ros.msg_conversions import msg_to_scene
    from ocm_ros.qos import LATCHED_STATE_QOS

    task = load_task(TASK)
    markers: list = []
    ros_session.node.create_subscription(MarkerArray, f'{NS}/sim/markers', markers.append,
                                         LATCHED_STATE_QOS,
                                         callback_group=ros_session.callback_group)
    assert wait_until(lambda: markers, 10.0)  # the latched start-up markers
    reply = _reset(ros_session, 3)
    assert reply.success, reply.error_msg
    assert wait_until(lambda: len(markers) >= 2, 10.0)
    after_reset = len(markers)
    held = task.object_ids[0]
    for object_id in task.object_ids:
        moved = _transition(ros_session, 'move', object_id)
        assert moved.success, moved.error_msg
    picked = _transition(ros_session, 'pick', held)
    assert picked.success, picked.error_msg
    k = task.object_ids.index(held)
    lifted = msg_to_scene(picked.scene).positions[k]
    assert lifted[2] > msg_to_scene(reply.scene).positions[k][2] + 0.01
    assert wait_until(lambda: len(markers) > after_reset, 10.0)
    time.sleep(0.5)  # the session spins in its own thread: late markers would arrive
    assert len(markers) == after_reset + 1, 'the moves of the empty arm sent markers'
    pose = markers[-1].markers[k].pose.position
    np.testing.assert_allclose([pose.x, pose.y, pose.z], lifted, atol=1e-9)


@pytest.mark.parametrize('skill,object_id,timeout_s,code,phrase', [
    ('fly', 'red_cube', 0.0, 2, 'fly'),
    ('pick', 'no_such_object', 0.0, 1, 'no_such_object'),
    ('pick', 'x' * 1_000_000, 0.0, 3, '1000000 characters long'),
    ('', '', 0.0, 2, ''),
    # Regression: the id was passed as `object_id or None`, so '' read "unknown object 'None'".
    ('move', '', 0.0, 1, "unknown object ''"),
    ('move', 'red_cube', math.nan, 3, 'finite'),
    ('move', 'red_cube', math.inf, 3, 'finite'),
    ('move', 'red_cube', 1e30, 3, 'must lie in'),
])
def test_bad_transition_requests_get_a_clear_error_and_the_node_keeps_serving(
        abstract_sim, ros_session, skill, object_id, timeout_s, code, phrase):
    assert _reset(ros_session, 1).success
    bad = _transition(ros_session, skill, object_id, timeout_s)
    assert not bad.success
    assert bad.error_code == code, bad.error_msg
    assert phrase in bad.error_msg
    assert len(bad.error_msg) <= 1000
    good = _transition(ros_session, 'move', 'red_cube')
    assert good.success, good.error_msg
    assert good.scene.commands_done == bad.scene.commands_done + 1
    assert abstract_sim.alive()


@pytest.mark.parametrize('params,phrase', [
    (('backend:=abstract', 'publish_images:=true'), 'publish_images needs backend physics'),
    (('backend:=dream',), "parameter backend must be one of ['physics', 'abstract'], got 'dream'"),
])
def test_a_bad_world_parameter_stops_the_sim_node_at_start_with_code_2(launch, params,
                                                                       phrase):
    args = ['--ros-args', '-p', f'task:={TASK}']
    for param in params:
        args += ['-p', param]
    proc = launch('ocm_sim', 'sim_node', *args)
    assert wait_until(lambda: not proc.alive(), 30.0)
    assert proc.popen.returncode == 2, proc.output()
    assert phrase in proc.output()
    assert 'Traceback' not in proc.output()


def test_skills_over_the_abstract_sim_and_perception_solve_the_task(launch, ros_session):
    """The skill server's graph_abstract backend: its ExecuteSkill goals become the sim
    node's transitions, its scenes are perception's (lockstep by commands_done), and the
    optimal plan solves the task as in-process."""
    from ocm_core.markov import scene_reward_terms, SKILLS
    from ocm_core.planner import optimal_plan
    from ocm_core.reward import make_reward_fn
    from ocm_core.task import load_task
    from ocm_interfaces.action import ExecuteSkill
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.msg_conversions import msg_to_scene

    task = load_task(TASK)
    launch('ocm_sim', 'sim_node', '--ros-args', '-p', f'task:={TASK}', '-p',
           'backend:=abstract')
    launch('ocm_perception', 'perception_node', '--ros-args', '-p', f'task:={TASK}')
    launch('ocm_skills', 'skill_server', '--ros-args', '-p', f'task:={TASK}', '-p',
           'backend:=graph_abstract')
    wait_for_service(ros_session, ResetWorld, f'{NS}/reset_world', timeout_s=90.0)
    reply = None

    def reset_done() -> bool:
        nonlocal reply
        reply = ros_session.call_service(ResetWorld, f'{NS}/reset_world',
                                         ResetWorld.Request(seed=11), timeout_s=30.0)
        return reply.success

    assert wait_until(reset_done, 60.0, period_s=0.5), reply.error_msg
    scene = msg_to_scene(reply.scene)
    np.testing.assert_allclose(
        scene.positions, task.sample_initial_scene(np.random.default_rng(11)).positions,
        atol=1e-6)
    counts = [reply.scene.commands_done]
    result = None
    for skill, obj in optimal_plan(task):
        _status, result = ros_session.send_goal(ExecuteSkill, f'{NS}/execute_skill',
                                                ExecuteSkill.Goal(skill=SKILLS[skill],
                                                                  object_id=task.object_ids[obj]),
                                                timeout_s=30.0)
        assert result.success, result.error_msg
        counts.append(result.scene.commands_done)
    assert counts == list(range(counts[0], counts[0] + len(counts)))
    reward_fn = make_reward_fn('ocm', task, task.instantiate_target(scene))
    assert scene_reward_terms(task, reward_fn, msg_to_scene(result.scene)).matched[0]
    _status, refused = ros_session.send_goal(ExecuteSkill, f'{NS}/execute_skill',
                                             ExecuteSkill.Goal(skill='place',
                                                               object_id=task.object_ids[0]),
                                             timeout_s=30.0)
    assert not refused.success and refused.error_code == 5, refused.error_msg  # empty cup


#: Fuzzed requests per service of the abstract sim node (two streams at once: BUSY too).
FUZZ_REQUESTS = 150


def test_fuzzed_transition_and_reset_requests_get_answers_and_the_node_keeps_serving(
        abstract_sim, ros_session):
    """test_fuzz.py's generator and rules on ``ocm/sim/run_skill`` and
    ``ocm/sim/reset_world``, from two threads at once: every call answered, success agrees
    with the error code, bounded messages; then the node still serves correctly."""
    import threading

    from test_fuzz import _run_stream, CALL_TIMEOUT_S, Fuzzer, KNOWN_IDS, SKILLS, Stream

    from ocm_interfaces.srv import ResetWorld, RunSkill

    valid = _reset(ros_session, 1)
    assert valid.success, valid.error_msg

    def service(srv, name):
        return lambda request: ros_session.call_service(srv, name, request,
                                                        timeout_s=CALL_TIMEOUT_S,
                                                        process_alive=abstract_sim.alive)

    plans = [
        ('run_skill', lambda f: RunSkill.Request(skill=f.string(SKILLS),
                                                 object_id=f.string(KNOWN_IDS),
                                                 timeout_s=f.timeout()),
         service(RunSkill, f'{NS}/sim/run_skill')),
        ('reset_world', lambda f: ResetWorld.Request(seed=f.int64()),
         service(ResetWorld, f'{NS}/sim/reset_world')),
    ]
    streams, workers = [], []
    for index, (name, make, call) in enumerate(plans):
        fuzzer = Fuzzer(20261216 + index, valid.scene)
        stream = Stream(name)
        streams.append(stream)
        workers.append(threading.Thread(
            target=_run_stream, args=(stream, lambda f=fuzzer, m=make: m(f), call,
                                      abstract_sim, FUZZ_REQUESTS), daemon=True))
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(300.0)
    report = '\n'.join(f'{s.name}: {dict(s.counts)} codes {dict(s.codes)} {s.problems}'
                       for s in streams)
    assert not any(w.is_alive() for w in workers), report
    assert abstract_sim.alive(), f'{report}\n{abstract_sim.output()[-3000:]}'
    for stream in streams:
        assert stream.problems == [], report
        assert stream.counts['success'] + stream.counts['failure'] == FUZZ_REQUESTS, report
        assert stream.counts['failure'] > 0, report  # the fuzzer did send bad requests
    reply = _reset(ros_session, 3)
    assert reply.success and reply.seed == 3, reply.error_msg
    picked = _transition(ros_session, 'pick', 'yellow_cube')
    assert picked.success and picked.scene.held_object_id == 'yellow_cube', picked.error_msg


@pytest.mark.parametrize('node', ['sim_node', 'skill_server'])
def test_concurrent_resets_each_get_their_own_seed_and_scene(launch, ros_session, node):
    """Regression: both nodes filled a reset's reply (seed; the skill server also the
    scene) after releasing the arm lock, so a reset that ran meanwhile leaked into it:
    asked for seed 4, the reply said seed 7. Four clients reset at once; every successful
    reply must carry the seed asked for and that seed's scene (the others are BUSY)."""
    import threading

    from ocm_core.task import load_task
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.msg_conversions import msg_to_scene

    if node == 'sim_node':
        launch('ocm_sim', 'sim_node', '--ros-args', '-p', f'task:={TASK}', '-p',
               'backend:=abstract')
        name = f'{NS}/sim/reset_world'
    else:
        launch('ocm_skills', 'skill_server', '--ros-args', '-p', f'task:={TASK}', '-p',
               'backend:=abstract')
        name = f'{NS}/reset_world'
    wait_for_service(ros_session, ResetWorld, name)
    task = load_task(TASK)
    truth = {s: task.sample_initial_scene(np.random.default_rng(s)).positions
             for s in range(1, 9)}
    wrong, counts, lock = [], {'ok': 0, 'busy': 0}, threading.Lock()

    def client(k: int) -> None:
        for i in range(60):
            seed = 1 + (2 * k + i) % 8
            reply = ros_session.call_service(ResetWorld, name, ResetWorld.Request(seed=seed),
                                             timeout_s=20.0)
            with lock:
                if not reply.success:
                    assert reply.error_code == ResetWorld.Response.BUSY, reply.error_msg
                    counts['busy'] += 1
                    continue
                counts['ok'] += 1
                positions = msg_to_scene(reply.scene).positions
                if reply.seed != seed or not np.array_equal(positions, truth[seed]):
                    wrong.append((seed, reply.seed))

    workers = [threading.Thread(target=client, args=(k,)) for k in range(4)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(240.0)
    assert counts['ok'] > 0
    assert wrong == [], f'{len(wrong)} of {counts} replies of another reset: {wrong[:5]}'


def _graph_skill_server(launch, ros_session, sim_backend: str, skill_backend: str):
    """sim_node (``sim_backend``), perception_node and a skill server (``skill_backend``)
    of task b; returns ``reset(seed) -> ResetWorld reply`` on the skill server."""
    from ocm_interfaces.srv import ResetWorld

    launch('ocm_sim', 'sim_node', '--ros-args', '-p', f'task:={TASK}', '-p',
           f'backend:={sim_backend}')
    launch('ocm_perception', 'perception_node', '--ros-args', '-p', f'task:={TASK}')
    launch('ocm_skills', 'skill_server', '--ros-args', '-p', f'task:={TASK}', '-p',
           f'backend:={skill_backend}')
    wait_for_service(ros_session, ResetWorld, f'{NS}/reset_world', timeout_s=90.0)
    wait_for_service(ros_session, ResetWorld, f'{NS}/sim/reset_world', timeout_s=90.0)
    return lambda seed: ros_session.call_service(ResetWorld, f'{NS}/reset_world',
                                                 ResetWorld.Request(seed=seed), timeout_s=60.0)


@pytest.mark.parametrize('sim_backend,skill_backend,phrase', [
    ('abstract', 'graph', 'backend:=graph_abstract'),
    ('physics', 'graph_abstract', 'runs the physics world'),
])
def test_a_skill_backend_that_does_not_fit_the_sim_world_fails_its_reset_saying_why(
        launch, ros_session, sim_backend, skill_backend, phrase):
    reset = _graph_skill_server(launch, ros_session, sim_backend, skill_backend)
    reply = None

    def refused() -> bool:
        nonlocal reply
        reply = reset(2)
        return not reply.success and phrase in reply.error_msg

    assert wait_until(refused, 60.0, period_s=0.5), reply.error_msg


def test_a_transition_another_client_slipped_in_fails_the_step_not_the_lockstep(
        launch, ros_session):
    """The skill server counts the sim node's commands: a reply that counts more than its
    own one (another client called ocm/sim/run_skill meanwhile) fails the step with the
    reason, instead of taking a scene with a foreign transition in it as this step's."""
    from ocm_interfaces.action import ExecuteSkill

    reset = _graph_skill_server(launch, ros_session, 'abstract', 'graph_abstract')
    assert wait_until(lambda: reset(4).success, 60.0, period_s=0.5)
    assert _transition(ros_session, 'move', 'red_cube').success  # the foreign command
    _status, result = ros_session.send_goal(ExecuteSkill, f'{NS}/execute_skill',
                                            ExecuteSkill.Goal(skill='move',
                                                              object_id='yellow_cube'),
                                            timeout_s=30.0)
    assert not result.success and result.error_code == 14, result.error_msg
    assert 'another client' in result.error_msg
    assert reset(5).success  # a reset serves skills again
    _status, result = ros_session.send_goal(ExecuteSkill, f'{NS}/execute_skill',
                                            ExecuteSkill.Goal(skill='pick',
                                                              object_id='yellow_cube'),
                                            timeout_s=30.0)
    assert result.success, result.error_msg


def test_every_published_arm_state_shows_the_world_after_the_commands_it_counts(
        launch, ros_session):
    """Regression: the transition and its count took the world lock in two holds, so a
    detection tick in between published the world after command n labelled n - 1. With
    ticks at 200 Hz and 300 transitions that move the TCP each time, every arm state of
    count k must show the TCP the model has after k commands."""
    from ocm_core.backend import AbstractBackend
    from ocm_core.task import load_task
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.msg_conversions import msg_to_scene, pose_to_arrays

    launch('ocm_sim', 'sim_node', '--ros-args', '-p', f'task:={TASK}', '-p',
           'backend:=abstract', '-p', 'detection_rate_hz:=200.0')
    wait_for_service(ros_session, ResetWorld, f'{NS}/sim/reset_world')
    states = _arm_states(ros_session)
    reply = _reset(ros_session, 9)
    task = load_task(TASK)
    model = AbstractBackend(task)
    model.reset(msg_to_scene(reply.scene))
    start = reply.scene.commands_done
    tcp = {start: model.scene.ee_position.copy()}
    for k in range(300):
        oid = ('red_cube', 'yellow_cube')[k % 2]
        assert _transition(ros_session, 'move', oid).success
        model.execute('move', oid)
        tcp[start + k + 1] = model.scene.ee_position.copy()
    assert wait_until(lambda: any(s.commands_done == start + 300 for s in list(states)), 10.0)
    seen = [s for s in list(states) if s.world_id == reply.scene.world_id
            and s.episode == reply.scene.episode and s.commands_done >= start]
    wrong = [s.commands_done for s in seen
             if not np.allclose(pose_to_arrays(s.ee_pose)[0], tcp[s.commands_done])]
    assert len(seen) > 300  # ticks came in between the commands' own states
    assert wrong == [], f'{len(wrong)} of {len(seen)} arm states show another count'


class _ResetRightAfterRelease:
    """The node's arm lock, which starts another reset the moment it is released (once):
    the interleaving that concurrent clients hit only sometimes, made certain."""

    def __init__(self, lock, node, seed: int) -> None:
        self._lock, self._node, self._seed = lock, node, seed
        self.replies = []

    def acquire(self, *args, **kwargs):
        return self._lock.acquire(*args, **kwargs)

    def release(self) -> None:
        from ocm_interfaces.srv import ResetWorld

        self._lock.release()
        if not self.replies:
            self.replies.append(None)  # the inner reset releases too: once only
            self.replies[0] = self._node._on_reset_world(ResetWorld.Request(seed=self._seed),
                                                         ResetWorld.Response())

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


@pytest.mark.parametrize('node_name', ['sim_node', 'skill_server'])
def test_a_reset_reply_is_of_its_own_reset_when_another_runs_right_after_the_lock(
        ros_domain, node_name):
    """Regression, deterministic: another reset right after this one released the arm
    lock made this reply carry the other's seed (both nodes) and scene (skill server)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from ocm_core.task import load_task
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.msg_conversions import msg_to_scene

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        if node_name == 'sim_node':
            from ocm_sim.sim_node import SimNode as NodeClass
        else:
            from ocm_skills.skill_server_node import SkillServerNode as NodeClass
        node = NodeClass(context=context, parameter_overrides=[
            Parameter('task', value=TASK), Parameter('backend', value='abstract')])
        try:
            node._arm_lock = other = _ResetRightAfterRelease(node._arm_lock, node, seed=7)
            reply = node._on_reset_world(ResetWorld.Request(seed=4), ResetWorld.Response())
            assert other.replies[0].success and other.replies[0].seed == 7
            task = load_task(TASK)
            assert reply.success and reply.seed == 4, (reply.seed, reply.error_msg)
            np.testing.assert_array_equal(
                msg_to_scene(reply.scene).positions,
                task.sample_initial_scene(np.random.default_rng(4)).positions)
        finally:
            node.destroy_node()
    finally:
        context.try_shutdown()
