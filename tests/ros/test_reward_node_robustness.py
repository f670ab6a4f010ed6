"""The reward node cannot be knocked over (issue 8) and scores what the README promises.

Real reward-node processes on an isolated DDS domain; scenes are published on
``/ocm/scene`` from the test session as the skill server would, or come from a real
skill server (abstract backend).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest
import yaml

from harness.processes import wait_for_service
from ocm_ros.client import SkillClient

pytestmark = pytest.mark.ros

SECRET = 'hunter2-planted-secret'
MAX_MESSAGE = 1200  # limits.MAX_ERROR_CHARS plus the "... (N chars)" tail


def _start_reward_node(launch, ros_session, *params):
    from ocm_interfaces.srv import ComputeReward

    args = [a for p in params for a in ('-p', p)]
    proc = launch('ocm_learner', 'reward_node', '--ros-args', *args)
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward')
    return proc


def _scene_msg(task, scene, episode=0, world_id=''):
    from ocm_ros.msg_conversions import scene_to_msg

    return scene_to_msg(scene, episode=episode, world_id=world_id)


def _plan_scenes(task, scene):
    """Scenes after each action of the optimal plan from ``scene`` (abstract dynamics)."""
    from ocm_core import markov
    from ocm_core.planner import optimal_plan

    scenes = []
    for skill, obj in optimal_plan(task):
        scene, outcome = markov.transition(scene, skill, obj)
        assert outcome == markov.Outcome.SUCCESS
        scenes.append(scene)
    return scenes


def yaml_bomb(levels: int) -> str:
    """A few hundred bytes of YAML whose `name` expands to 9**levels strings."""
    items = ['&l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]']
    items += [f'&l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']' for i in range(1, levels)]
    return 'name: [' + ', '.join(items) + ']\n'


class ScenePublisher:
    """Publishes SceneState on /ocm/scene as the skill server does (latched)."""

    def __init__(self, session):
        from ocm_interfaces.msg import SceneState
        from ocm_learner.reward_node import LATCHED_STATE_QOS

        self.session = session
        self.pub = session.node.create_publisher(SceneState, '/ocm/scene', LATCHED_STATE_QOS)
        assert session.wait_for(lambda: self.pub.get_subscription_count() > 0, 20.0), \
            'the reward node never subscribed to /ocm/scene'

    def publish(self, msg):
        self.pub.publish(msg)
        # The reward node keeps one latched message per publisher: give it time to take
        # this one before the next (reliable, loopback: milliseconds).
        threading.Event().wait(0.3)


def _score_plan(skills, publisher, task, initial, episode, world_id):
    """Publish and score every scene of the optimal plan; returns the answers."""
    answers = []
    for scene in _plan_scenes(task, initial):
        msg = _scene_msg(task, scene, episode, world_id)
        if publisher is not None:
            publisher.publish(msg)
        answer = skills.compute_reward(msg)
        assert answer.success, answer.error_msg
        answers.append(answer)
    return answers


# -- defect 3: anchors of a restarted world ------------------------------------------------

def test_a_new_world_id_drops_the_old_anchors(launch, ros_session):
    """World A's episode 0 anchored the holed cubes; world B (a restarted skill server)
    starts its own episode 0 elsewhere: the optimal plan there must score as solved."""
    from harness.processes import wait_until
    from ocm_core.task import load_task

    proc = _start_reward_node(launch, ros_session, 'task:=c')
    skills = SkillClient(ros_session)
    task = load_task('c')
    publisher = ScenePublisher(ros_session)
    scene_a = task.sample_initial_scene(np.random.default_rng(0))
    scene_b = task.sample_initial_scene(np.random.default_rng(3))
    assert np.abs(scene_a.positions - scene_b.positions).max() > 0.05

    publisher.publish(_scene_msg(task, scene_a, 0, 'world-A'))
    first = skills.compute_reward(_scene_msg(task, scene_a, 0, 'world-A'))
    assert first.success and not first.task_complete
    # Part of the plan in world A, then the restart.
    for scene in _plan_scenes(task, scene_a)[:2]:
        publisher.publish(_scene_msg(task, scene, 0, 'world-A'))
        assert skills.compute_reward(_scene_msg(task, scene, 0, 'world-A')).success
    publisher.publish(_scene_msg(task, scene_b, 0, 'world-B'))
    assert wait_until(lambda: 'world-B' in proc.output(), 10.0), proc.output()[-3000:]
    answers = _score_plan(skills, publisher, task, scene_b, 0, 'world-B')
    assert [a.task_complete for a in answers] == [False] * (len(answers) - 1) + [True], \
        [round(a.reward, 3) for a in answers]
    assert answers[-1].reward == pytest.approx(task.r_final)
    assert answers[-2].reward < answers[-1].reward

    # A hand-written scene (no world id) counts as one of the world now publishing.
    final_b = _plan_scenes(task, scene_b)[-1]
    handwritten = skills.compute_reward(_scene_msg(task, final_b, 0, ''))
    assert handwritten.success and handwritten.task_complete


def test_without_world_ids_an_episode_counter_that_goes_back_is_a_restart(launch,
                                                                           ros_session):
    """Publishers that leave world_id empty: a restart shows as episode 1 -> 0."""
    from harness.processes import wait_until
    from ocm_core.task import load_task

    proc = _start_reward_node(launch, ros_session, 'task:=c')
    skills = SkillClient(ros_session)
    task = load_task('c')
    publisher = ScenePublisher(ros_session)
    rng = [task.sample_initial_scene(np.random.default_rng(s)) for s in (0, 1, 2, 3)]
    publisher.publish(_scene_msg(task, rng[0], 0))
    publisher.publish(_scene_msg(task, rng[1], 1))
    assert skills.compute_reward(_scene_msg(task, rng[1], 1)).success
    # Restart: episode 0 again, then a reset to episode 1 with another placement.
    publisher.publish(_scene_msg(task, rng[2], 0))
    assert wait_until(lambda: 'new world' in proc.output(), 10.0), proc.output()[-3000:]
    publisher.publish(_scene_msg(task, rng[3], 1))
    answers = _score_plan(skills, publisher, task, rng[3], 1, '')
    assert answers[-1].task_complete, [round(a.reward, 3) for a in answers]
    assert answers[-1].reward == pytest.approx(task.r_final)


def test_the_optimal_plan_scores_as_solved_after_a_real_skill_server_restart(launch,
                                                                              ros_session):
    """Needs the skill server to publish SceneState.world_id (new at every start)."""
    from ocm_core.markov import SKILLS
    from ocm_core.planner import optimal_plan
    from ocm_core.task import load_task
    from ocm_interfaces.srv import RunSkill

    _start_reward_node(launch, ros_session, 'task:=c')
    skills = SkillClient(ros_session)
    task = load_task('c')
    first = launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
                   '-p', 'task:=c', '-p', 'seed:=0')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    scene_a = skills.run_skill('arm_init').scene
    assert skills.compute_reward(scene_a).success          # anchors world A, episode 0
    assert first.stop() == 0

    launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
           '-p', 'task:=c', '-p', 'seed:=3')
    wait_for_service(ros_session, RunSkill, '/ocm/run_skill')
    scene = None
    for skill, obj in optimal_plan(task):
        answer = skills.run_skill(SKILLS[skill], task.object_ids[obj])
        assert answer.success, answer.error_msg
        scene = answer.scene
    assert scene.episode == scene_a.episode == 0
    assert scene.objects[0].pose.position.x != scene_a.objects[0].pose.position.x
    scored = skills.compute_reward(scene)
    assert scored.success, scored.error_msg
    assert scored.task_complete, (
        f"reward {scored.reward:.3f}: scored against the old server's anchors (world ids "
        f'{scene_a.world_id!r} -> {scene.world_id!r})')
    assert scored.reward == pytest.approx(task.r_final)


# -- issue 11: complete only when the gripper lets go ---------------------------------------

def test_a_block_held_at_its_target_pose_is_not_a_completed_task(launch, ros_session):
    from ocm_core.task import load_task

    _start_reward_node(launch, ros_session, 'task:=b')
    skills = SkillClient(ros_session)
    task = load_task('b')
    scene = task.sample_initial_scene(np.random.default_rng(4))
    red, yellow = task.index('red_cube'), task.index('yellow_cube')
    scene.positions[yellow] = scene.positions[red] + (0.0, 0.0, 0.05)   # exact target
    scene.ee_position = scene.positions[yellow] + (0.0, 0.0, 0.025)
    held = scene.copy()
    held.gripper_closed, held.held = True, yellow
    held.validate()
    released = scene.copy()
    released.validate()

    holding = skills.compute_reward(_scene_msg(task, held, 0, 'issue-11'))
    assert holding.success, holding.error_msg
    assert holding.distances == pytest.approx([0.0], abs=1e-9)   # at the target pose
    assert not holding.task_complete
    assert holding.reward < task.r_final
    let_go = skills.compute_reward(_scene_msg(task, released, 0, 'issue-11'))
    assert let_go.success and let_go.task_complete
    assert let_go.reward == pytest.approx(task.r_final)


# -- defects 4 and 11: SetTask paths ----------------------------------------------------------

@pytest.fixture
def task_folders(tmp_path):
    allowed, outside = tmp_path / 'allowed', tmp_path / 'outside'
    allowed.mkdir()
    outside.mkdir()
    from ocm_core.task import tasks_dir

    raw = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    raw['name'] = 'my_stack'
    (allowed / 'mine.yaml').write_text(yaml.safe_dump(raw))
    # Same names inside and out; only the files outside hold the secret.
    for folder, word in ((allowed, 'inside-the-folder'), (outside, SECRET)):
        (folder / 'broken.yaml').write_text(f'name: x\nobjects: [{word}\n')
        (folder / 'keys.yaml').write_text(f'{word}: 1\n')
    (allowed / 'out.yaml').symlink_to(outside / 'keys.yaml')
    return allowed, outside


def test_set_task_reads_task_files_only_inside_the_allowed_folders(launch, ros_session,
                                                                    task_folders):
    from ocm_interfaces.srv import SetTask

    allowed, outside = task_folders
    proc = _start_reward_node(launch, ros_session, 'task:=b', f'task_dirs:={allowed}')
    skills = SkillClient(ros_session)

    def refused(task, code, *phrases):
        answer = skills.set_task(task=task)
        assert not answer.success and answer.error_code == code, (task, answer)
        for phrase in phrases:
            assert phrase in answer.error_msg, (task, answer.error_msg)
        assert SECRET not in answer.error_msg
        assert len(answer.error_msg) < MAX_MESSAGE
        return answer.error_msg

    unknown = SetTask.Response.UNKNOWN_TASK
    refused('', unknown, 'no task given: name a built-in task (a, b, c, d)', str(allowed))
    refused('/etc', unknown, "'/etc' is not allowed: task files must lie in", str(allowed))
    for path in ('/etc/passwd', '/dev/zero', '/no/such/file.yaml', str(outside / 'keys.yaml'),
                 str(outside / 'broken.yaml'), '../outside/broken.yaml', 'out.yaml',
                 f'{allowed}/../outside/keys.yaml'):
        refused(path, unknown, 'is not allowed')
    refused('zz', unknown, "unknown task 'zz'; built-in tasks: a, b, c, d")
    refused('missing.yaml', unknown, 'does not exist in')
    refused('x' * 10_000_000, unknown, 'characters long; the limit is 256')
    # Inside an allowed folder: the clear errors of the task loader (file, field, reason).
    broken = skills.set_task(task='broken.yaml')
    assert not broken.success and broken.error_code == SetTask.Response.INVALID_TASK
    assert 'broken.yaml' in broken.error_msg and 'invalid YAML' in broken.error_msg
    assert 'inside-the-folder' in broken.error_msg          # its own line, as the CLI does
    good = skills.set_task(task='mine.yaml')
    assert good.success and good.task_name == 'my_stack', good.error_msg
    assert skills.set_task(task='task_c.yaml').task_name == 'task_c'
    assert skills.set_task(task='b').task_name == 'task_b'
    log = proc.output()
    assert SECRET not in log
    assert proc.alive()


def test_huge_and_hostile_task_yaml_is_refused_at_once(launch, ros_session):
    from ocm_interfaces.srv import SetTask

    proc = _start_reward_node(launch, ros_session, 'task:=b')
    skills = SkillClient(ros_session)
    bomb = yaml_bomb(8)
    for text, phrase in ((bomb, 'anchors and aliases'),
                         ('name: ' + 'x' * 10_000_000, 'the limit is 65536 bytes'),
                         ('name: ' + '[' * 20_000, 'nested deeper than'),
                         ('name: b\nobjects: [' + 'a' * 60_000, 'invalid YAML')):
        # 10 s: the old node took 14 s for the 10 MB text and minutes for the bomb.
        answer = ros_session.call_service(SetTask, '/ocm/set_task',
                                          SetTask.Request(task_yaml=text), timeout_s=10.0)
        assert not answer.success and answer.error_code == SetTask.Response.INVALID_TASK
        assert phrase in answer.error_msg, answer.error_msg
        assert len(answer.error_msg) < MAX_MESSAGE
    assert proc.alive()
    assert len(proc.output()) < 50_000
    assert skills.set_task(task='c').success


# -- defects 8 and 9: absurd scenes -----------------------------------------------------------

def test_absurd_scenes_are_refused_with_clear_messages(launch, ros_session):
    from geometry_msgs.msg import Quaternion

    from ocm_core.limits import MAX_OBJECTS
    from ocm_core.task import load_task
    from ocm_interfaces.msg import ObjectState
    from ocm_interfaces.srv import ComputeReward

    proc = _start_reward_node(launch, ros_session, 'task:=b')
    skills = SkillClient(ros_session)
    task = load_task('b')
    base = task.sample_initial_scene(np.random.default_rng(0))

    def scene():
        return _scene_msg(task, base, 0, 'absurd')

    def edit(fn):
        msg = scene()
        fn(msg)
        return msg

    def set_attr(path, value):
        def fn(msg):
            target = msg
            *parents, last = path.split('.')
            for part in parents:
                target = target.objects[int(part)] if part.isdigit() else getattr(target,
                                                                                 part)
            setattr(target, last, value)
        return fn

    invalid = ComputeReward.Response.INVALID_SCENE
    cases = [
        (set_attr('0.pose.position.x', 1e300), invalid, 'outside the workspace'),
        (set_attr('1.pose.position.z', -11.0), invalid, 'outside the workspace'),
        (set_attr('ee_pose.position.y', 1e12), invalid, 'ee_pose.position.y'),
        (set_attr('ee_pose.position.x', math.nan), invalid, 'NaN'),
        (set_attr('0.size.x', -0.05), invalid, 'size.x must lie in (0, 2]'),
        (set_attr('2.size.z', 0.0), invalid, 'give the sizes of all objects'),
        (set_attr('0.size.y', 1e9), invalid, 'size.y must lie in (0, 2]'),
        (set_attr('0.size.y', math.nan), invalid, 'NaN'),
        (set_attr('1.hole_side', math.nan), invalid, 'hole_side contains NaN'),
        (set_attr('1.hole_side', -1.0), invalid, 'hole_side must lie in [0, 2]'),
        (set_attr('0.pose.orientation.w', math.nan), invalid, 'NaN'),
        (set_attr('0.pose.orientation.w', 3.0), invalid, 'not a rotation: norm 3'),
        (set_attr('ee_pose.orientation.x', math.inf), invalid, 'NaN or inf'),
        (lambda m: setattr(m.ee_pose, 'orientation', Quaternion(w=1e-3, x=0.0, y=0.0, z=0.0)),
         invalid, 'ee_pose.orientation is not a rotation: norm 0.001'),
        (set_attr('1.id', 'red_cube'), invalid, "objects[1].id 'red_cube' is a duplicate"),
        (set_attr('1.id', ''), invalid, 'objects[1].id is empty'),
        (set_attr('1.id', 'y' * 10_000_000), invalid, 'characters long; the limit is 256'),
        (set_attr('held_object_id', 'h' * 10_000_000), invalid, 'is not one of the objects'),
        (set_attr('world_id', 'w' * 10_000_000), invalid, 'world_id is 10000000 characters'),
        (lambda m: m.objects.extend([ObjectState(id=f'o{i}') for i in range(MAX_OBJECTS)]),
         invalid, f'the limit is {MAX_OBJECTS}'),
        (set_attr('1.id', 'ghost'), ComputeReward.Response.UNKNOWN_OBJECT, "'ghost'"),
    ]
    for fn, code, phrase in cases:
        answer = skills.compute_reward(edit(fn))
        assert not answer.success and answer.error_code == code, (phrase, answer.error_msg)
        assert phrase in answer.error_msg, answer.error_msg
        assert len(answer.error_msg) < MAX_MESSAGE
        assert math.isfinite(answer.reward)

    # Still good: a slightly non-unit quaternion is normalised, unset sizes and
    # orientations (all zero) mean the task's sizes and identity.
    tilted = edit(set_attr('0.pose.orientation.w', 1.5))
    assert skills.compute_reward(tilted).success

    def unset(msg):
        for obj in msg.objects:
            obj.size.x = obj.size.y = obj.size.z = 0.0
            obj.pose.orientation.w = 0.0
    plain = skills.compute_reward(edit(unset))
    reference = skills.compute_reward(scene())
    assert plain.success and plain.reward == pytest.approx(reference.reward)
    assert proc.alive() and len(proc.output()) < 100_000


# -- defect 10: parameters ----------------------------------------------------------------------

@pytest.mark.parametrize('param,phrase', [
    ('reward:=bogus', "parameter reward must be one of ['ocm', 'linear']"),
    ('task_dirs:=/no/such/folder', "parameter task_dirs: '/no/such/folder' is not a folder"),
    ('task:=/etc', '/etc is not a task file'),
    ("task:=''", 'no task given'),
    ('task:=', "Couldn't parse parameter override rule"),
])
def test_bad_start_parameters_exit_with_code_2_and_say_why(ros_env, param, phrase):
    run = subprocess.run([sys.executable, '-m', 'ocm_bringup.cli', 'run', 'ocm_learner',
                          'reward_node', '--ros-args', '-p', param],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stdout + run.stderr
    assert phrase in run.stderr, run.stderr
    assert 'Traceback' not in run.stderr


def test_run_time_parameter_changes_are_checked(launch, ros_session, tmp_path):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from ocm_core.task import load_task

    _start_reward_node(launch, ros_session, 'task:=b')
    skills = SkillClient(ros_session)
    task = load_task('b')
    scene = _scene_msg(task, task.sample_initial_scene(np.random.default_rng(0)), 0, 'p')

    def set_param(name, value):
        request = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=value))])
        answer = ros_session.call_service(SetParameters, '/reward_node/set_parameters',
                                          request)
        return answer.results[0]

    assert skills.compute_reward(scene).reward != task.linear_step_reward
    bogus = set_param('reward', 'bogus')
    assert not bogus.successful and "one of ['ocm', 'linear']" in bogus.reason
    assert set_param('task', 'a').successful is False          # read-only
    assert set_param('task_dirs', '/').successful is False     # read-only: least privilege
    assert set_param('reward', 'linear').successful
    assert skills.compute_reward(scene).reward == pytest.approx(task.linear_step_reward)


# -- defect 7: shutdown -----------------------------------------------------------------------

@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_a_signal_right_after_start_stops_the_node_with_code_0(launch, sig):
    from harness.processes import wait_until

    for _ in range(5):
        proc = launch('ocm_learner', 'reward_node')
        # Signal the moment start-up ends: the old node's spin() then failed to create its
        # executor on the context SIGTERM had shut down (RCLError, exit code 1).
        assert wait_until(lambda p=proc: 'reward node ready' in p.output(), 60.0,
                          period_s=0.0005), proc.output()
        proc.signal(sig)
        proc.popen.wait(10.0)
        log = proc.output()
        assert proc.popen.returncode == 0, log
        assert 'Traceback' not in log, log


def test_ctrl_c_stops_the_node_although_a_yaml_bomb_was_sent(launch, ros_session):
    from ocm_interfaces.srv import SetTask

    proc = _start_reward_node(launch, ros_session, 'task:=b')
    client = ros_session.node.create_client(SetTask, '/ocm/set_task',
                                            callback_group=ros_session.callback_group)
    assert client.wait_for_service(timeout_sec=10.0)
    answered = threading.Event()
    future = client.call_async(SetTask.Request(task_yaml=yaml_bomb(8)))
    future.add_done_callback(lambda _f: answered.set())
    # The old node expanded the bomb into a 351 MB message for 6 s, then spent seconds
    # in C code logging and serialising it, deaf to SIGINT (minutes for a bigger bomb).
    answered.wait(10.0)
    proc.signal(signal.SIGINT)
    try:
        proc.popen.wait(3.0)
    except subprocess.TimeoutExpired:
        pytest.fail('the reward node ignored SIGINT for 3 s')
    finally:
        ros_session.node.destroy_client(client)
    assert proc.popen.returncode == 0, proc.output()[-2000:]
    assert future.done() and not future.result().success
    assert os.path.getsize(proc.log_path) < 100_000


def test_later_scenes_of_an_episode_keep_its_first_as_the_anchor(launch, ros_session):
    """Every skill publishes its scene; only an episode's first one on ocm/scene anchors
    the target. With the later ones dropped before conversion, the anchor must still be
    that first scene: not a later scene that moved the holed cubes (as no skill does),
    nor the first scene scored; and the next episode anchors to its own first scene."""
    from ocm_core.task import load_task

    _start_reward_node(launch, ros_session, 'task:=c')
    skills = SkillClient(ros_session)
    task = load_task('c')
    publisher = ScenePublisher(ros_session)
    initial = task.sample_initial_scene(np.random.default_rng(0))
    elsewhere = task.sample_initial_scene(np.random.default_rng(3))
    for episode, first, other in ((5, initial, elsewhere), (6, elsewhere, initial)):
        publisher.publish(_scene_msg(task, first, episode, 'world-K'))
        for _ in range(3):  # later scenes of the episode (another placement)
            publisher.publish(_scene_msg(task, other, episode, 'world-K'))
        # Scored first, a scene of the other placement would anchor a node that took
        # nothing from ocm/scene: the plan from the first scene would never match.
        assert skills.compute_reward(_scene_msg(task, other, episode, 'world-K')).success
        answers = _score_plan(skills, None, task, first, episode, 'world-K')
        assert answers[-1].task_complete, [round(a.reward, 3) for a in answers]
        assert answers[-1].reward == pytest.approx(task.r_final)
