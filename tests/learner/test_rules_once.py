"""Each rule of the robot is written once (issue 9): the single-scene path (``Scene``,
``markov.check_preconditions`` / ``transition`` / ``step_result``) and the batched env
(``BatchedAbstractEnv``) give the same answers on 2,000 seeded scenes of every task,
initial ones and the stacked / held states random valid actions lead to, some with
jittered poses so the tolerances are crossed. A rule re-derived in one path and changed
there fails these tests."""

from dataclasses import replace
import math

import numpy as np
import pytest
import yaml

from ocm_core import cell, markov
from ocm_core.reward import make_reward_fn
from ocm_core.scene import blocked_objects, stack_tops, support_relations
from ocm_core.task import HOLE_CLEARANCE, load_task, tasks_dir, TaskValidationError
from ocm_learner.envs import BatchedAbstractEnv

TASKS = ('a', 'b', 'c', 'd')
N_SCENES = 2000


def _scenes(task, count=N_SCENES, seed=0):
    """Initial scenes and the states random valid actions reach (every fourth jittered
    by ~1 cm: objects near, not exactly at, each other's faces and the reach limits)."""
    rng = np.random.default_rng(seed)
    scenes = []
    while len(scenes) < count:
        s = task.sample_initial_scene(rng)
        scenes.append(s)
        for _ in range(int(rng.integers(1, 9))):
            valid = np.argwhere(markov.action_mask(s))
            k, o = valid[rng.integers(len(valid))]
            s, _ = markov.transition(s, int(k), int(o))
            if rng.random() < 0.25:
                s = s.copy()
                s.positions += rng.normal(0.0, 0.01, s.positions.shape)
                s.ee_position += rng.normal(0.0, 0.01, 3)
            if rng.random() < 0.1:
                # One object (with whatever stands on it) slid out towards the reach
                # limit or beyond, or in towards the base.
                s = s.copy()
                i = int(rng.integers(s.n_objects))
                radius = np.hypot(*s.positions[i, :2])
                s.positions[i, :2] *= rng.uniform(0.15, 0.9) / radius
            scenes.append(s)
    return scenes[:count]


def _arrays(scenes):
    pos = np.stack([s.positions for s in scenes])
    held = np.array([-1 if s.held is None else s.held for s in scenes])
    closed = np.array([s.gripper_closed for s in scenes])
    return pos, held, closed


def _batched_env(task, scenes, target):
    """A BatchedAbstractEnv whose B = len(scenes) episodes are in ``scenes``."""
    env = BatchedAbstractEnv(task, num_envs=len(scenes))
    env.pos[:], env.held[:], env.closed[:] = _arrays(scenes)
    env.quat[:] = np.stack([s.quaternions for s in scenes])
    env.ee[:] = np.stack([s.ee_position for s in scenes])
    env.eeq[:] = np.stack([s.ee_quaternion for s in scenes])
    env.target[:] = target
    return env


@pytest.fixture(scope='module', params=TASKS)
def task_scenes(request):
    task = load_task(request.param)
    scenes = _scenes(task)
    # The sample must hold what the rules are about: stacks, held objects, refusals.
    assert sum(s.held is not None for s in scenes) > 100
    assert sum(bool(s.blocked().any()) for s in scenes) > 100
    return task, scenes


def _reachable_reference(p) -> bool:
    """The reach rule of docs/architecture.md in plain python: horizontal radius in
    [REACH_RADIUS_MIN, REACH_RADIUS_MAX], z from the table to a ceiling that is
    REACH_Z_MAX out to REACH_FAR_RADIUS and falls linearly to REACH_Z_AT_MAX_RADIUS."""
    x, y, z = (float(v) for v in p)
    r = math.hypot(x, y)
    slope = ((cell.REACH_Z_MAX - cell.REACH_Z_AT_MAX_RADIUS)
             / (cell.REACH_RADIUS_MAX - cell.REACH_FAR_RADIUS))
    ceiling = cell.REACH_Z_MAX - slope * max(r - cell.REACH_FAR_RADIUS, 0.0)
    return (cell.REACH_RADIUS_MIN <= r <= cell.REACH_RADIUS_MAX
            and cell.TABLE_Z <= z <= ceiling)


def test_reach_of_many_points_follows_the_rule(task_scenes):
    _, scenes = task_scenes
    points = np.concatenate([np.stack([s.ee_position for s in scenes]),
                             np.concatenate([s.positions for s in scenes])])
    expected = np.array([_reachable_reference(p) for p in points])
    np.testing.assert_array_equal(cell.reachable_mask(points), expected)
    assert 0 < expected.sum() < len(expected)


def test_table_hover_reach_is_the_reach_of_the_hover_pose():
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.8, 0.8, (3000, 2))
    heights = rng.uniform(0.02, 0.6, 3000)
    expected = np.array([_reachable_reference((x, y, cell.TABLE_Z + h + cell.HOVER_HEIGHT))
                         for (x, y), h in zip(xy, heights)])
    np.testing.assert_array_equal(cell.table_hover_reachable(xy, heights), expected)
    assert 0 < expected.sum() < len(expected)


def test_a_region_whose_hover_pose_is_above_the_reach_is_refused(tmp_path):
    """The placement check applies the whole reach rule, not the radius alone: task b
    with a 40 cm pole (hover pose 0.50 m high, the ceiling at the far corner 0.697 m
    from the base is 0.43 m) is refused; the same pole in a nearer region is accepted."""
    raw = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    raw['distractors'].append({'id': 'pole', 'shape': 'cylinder', 'color': 'blue',
                               'dimensions': {'height': 0.4}})
    path = tmp_path / 'pole.yaml'
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(TaskValidationError,
                       match=r'placement.*hover pose over .pole. .*0\.500 m high'):
        load_task(path)
    raw['placement']['x'] = [0.30, 0.45]
    path.write_text(yaml.safe_dump(raw))
    task = load_task(path)
    scene = task.sample_initial_scene(np.random.default_rng(0))
    hover = markov.hover_positions(scene.positions, scene.sizes, -1)
    assert cell.reachable_mask(hover).all()


def test_blocking_of_one_scene_and_of_the_batch_agree(task_scenes):
    task, scenes = task_scenes
    pos, held, _ = _arrays(scenes)
    on_top, inside = support_relations(pos, task.sizes, task.hole_sides, held)
    blocked = blocked_objects(pos, task.sizes, task.hole_sides, held)
    tops = stack_tops(pos, task.sizes, task.hole_sides, held)
    n = task.n_objects
    for b, s in enumerate(scenes):
        for i in range(n):
            assert np.flatnonzero(on_top[b, :, i]).tolist() == s.objects_on_top_of(i)
            assert np.flatnonzero(inside[b, :, i]).tolist() == s.objects_inside(i)
        np.testing.assert_array_equal(blocked[b], s.blocked())
        np.testing.assert_array_equal(
            tops[b], stack_tops(s.positions, s.sizes, s.hole_sides,
                                -1 if s.held is None else s.held))


def test_fits_into_of_one_pair_and_the_table_agree(task_scenes):
    task, scenes = task_scenes
    table = markov.fits_table(task.sizes, task.hole_sides)
    s = scenes[0]
    n = task.n_objects
    # The fits-into rule in plain python: a through-hole at least as wide as the object's
    # xy extent plus the clearance on each side.
    expected = np.array([[bool(s.hole_sides[t] > 0.0 and all(
        s.sizes[o, axis] + 2 * HOLE_CLEARANCE <= s.hole_sides[t] for axis in (0, 1)))
        for t in range(n)] for o in range(n)])
    np.testing.assert_array_equal(table, expected)
    single = np.array([[markov.fits_into(s, o, t) for t in range(n)] for o in range(n)])
    np.testing.assert_array_equal(single, expected)
    if task.hole_sides.any():
        assert table.any()  # a cylinder fits the holed cube of task c / d
    assert not table[np.arange(n), np.arange(n)].any()


def test_preconditions_of_one_scene_and_of_the_batched_env_agree(task_scenes):
    task, scenes = task_scenes
    env = _batched_env(task, scenes, np.zeros((len(task.member_indices), 7)))
    table = env._table()
    mask = env.action_masks()
    n = task.n_objects
    rng = np.random.default_rng(2)
    seen = set()
    for b, s in enumerate(scenes):
        # Every (skill, object) of a scene in 1 of 4 scenes, three of them in the others.
        pairs = [(k, o) for k in range(len(markov.SKILLS)) for o in range(n)]
        if b % 4:
            pairs = [pairs[j] for j in rng.choice(len(pairs), 3, replace=False)]
        for k, o in pairs:
            outcome = markov.check_preconditions(s, k, o)
            seen.add(int(outcome))
            if k != markov.ARM_INIT:
                assert table[b, k, o] == outcome, (b, k, o)
        np.testing.assert_array_equal(mask[b], markov.action_mask(s))
    assert {int(markov.Outcome.UNREACHABLE), int(markov.Outcome.TARGET_OCCUPIED),
            int(markov.Outcome.PICK_WHILE_HOLDING)} <= seen


def test_transitions_and_step_results_of_one_scene_and_of_the_batched_env_agree(task_scenes):
    """Any action, valid or not (request errors too), on every scene: the batched step
    leaves the state markov.transition gives and the reward step_result gives."""
    task, scenes = task_scenes
    task = replace(task, max_steps=5)
    rng = np.random.default_rng(1)
    n, b = task.n_objects, len(scenes)
    skill = rng.integers(-1, len(markov.SKILLS) + 1, b)
    obj = rng.integers(-1, n + 1, b)
    steps = rng.integers(0, task.max_steps, b)
    target = task.instantiate_target(scenes[0]).poses
    env = _batched_env(task, scenes, target)
    env.steps[:] = steps
    # A batch of one episode per scene, stepped without autoreset of finished ones.
    env._reset_one = lambda i: None
    _, reward, terminated, truncated, info = env.step(np.stack([skill, obj], axis=1))
    reward_fn = make_reward_fn('ocm', task, target)
    outcomes = set()
    for i, s in enumerate(scenes):
        after, outcome = markov.transition(s, int(skill[i]), int(obj[i]))
        outcomes.add(int(outcome))
        r, term, trunc, single = markov.step_result(task, reward_fn, after, outcome,
                                                    int(steps[i]) + 1)
        np.testing.assert_array_equal(env.pos[i], after.positions)
        np.testing.assert_array_equal(env.ee[i], after.ee_position)
        np.testing.assert_array_equal(env.eeq[i], after.ee_quaternion)
        assert env.held[i] == (-1 if after.held is None else after.held)
        assert env.closed[i] == after.gripper_closed
        assert reward[i] == r and terminated[i] == term and truncated[i] == trunc, i
        got = info['final_info'] if (term or trunc) else info
        assert got['outcome'][i] == int(outcome)
        assert got['penalty'][i] == single['penalty']
        assert got['left_workspace'][i] == single['left_workspace']
    assert {int(markov.Outcome.SUCCESS), int(markov.Outcome.UNKNOWN_SKILL),
            int(markov.Outcome.UNKNOWN_OBJECT)} <= outcomes


def test_check_preconditions_keeps_refusing_what_is_not_an_index():
    scene = load_task('b').sample_initial_scene(np.random.default_rng(0))
    assert markov.check_preconditions(scene, 1.0, 0) == markov.Outcome.UNKNOWN_SKILL
    assert markov.check_preconditions(scene, 10 ** 30, 0) == markov.Outcome.UNKNOWN_SKILL
    assert markov.check_preconditions(scene, markov.MOVE, 10 ** 30) \
        == markov.Outcome.UNKNOWN_OBJECT
    assert markov.check_preconditions(scene, markov.ARM_INIT, 'x') == markov.Outcome.SUCCESS
    assert markov.transition(scene, markov.PICK, -1)[1] == markov.Outcome.UNKNOWN_OBJECT


def test_refusals_have_one_wording():
    """check_action (both backends) words every refusal through refusal_message."""
    task = load_task('b')
    scene = task.sample_initial_scene(np.random.default_rng(0))
    out, msg, k, o = markov.check_action(scene, 'fly', 'red_cube')
    assert (out, k, o) == (markov.Outcome.UNKNOWN_SKILL, -1, -1) and 'fly' in msg
    out, msg, k, o = markov.check_action(scene, 'pick', 'x' * 500)
    assert out == markov.Outcome.UNKNOWN_OBJECT and k == markov.PICK and len(msg) < 300
    out, msg, _, _ = markov.check_action(scene, 'place', 'red_cube')
    assert out == markov.Outcome.PLACE_WHILE_EMPTY
    assert msg == markov.refusal_message(out, 'place', 'red_cube', scene)
    assert msg == 'place(red_cube): the gripper holds nothing'
    assert markov.check_action(scene, 'arm_init', None)[:2] == (markov.Outcome.SUCCESS, '')


def _observation_reference(s) -> list:
    """The state layout of ocm_core/scene.py's docstring in plain python."""
    obs = []
    for i in range(s.n_objects):
        obs += list(s.positions[i]) + list(s.quaternions[i])
    obs += list(s.ee_position) + list(s.ee_quaternion) + [1.0 if s.gripper_closed else 0.0]
    return obs


def test_observations_of_the_batched_env_and_of_a_scene_follow_the_layout(task_scenes):
    task, scenes = task_scenes
    env = _batched_env(task, scenes, np.zeros((len(task.member_indices), 7)))
    batch = env._obs()
    assert batch.dtype == np.float32 and batch.shape == (len(scenes), 7 * task.n_objects + 8)
    for b, s in enumerate(scenes):
        # Unit quaternions may round beyond 1 in float32: both clip them to [-1, 1].
        expected = np.array(_observation_reference(s), dtype=np.float32)
        quat = np.zeros(len(expected), dtype=bool)
        for m in range(task.n_objects + 1):
            quat[7 * m + 3:7 * m + 7] = True
        expected[quat] = np.clip(expected[quat], -1.0, 1.0)
        np.testing.assert_array_equal(batch[b], expected)
        np.testing.assert_array_equal(s.observation(), expected)
        members = np.array(_observation_reference(s)[:-1]).reshape(-1, 7)
        np.testing.assert_array_equal(s.member_poses(), members)


def test_the_reward_of_a_scene_is_the_reward_of_its_member_poses(task_scenes):
    """markov.reward_terms (step_result, the batched env, the reward node) scores the
    task's members, reference first, with the at-rest rule: checked against a
    configuration assembled by hand from the member ids."""
    task, scenes = task_scenes
    target = task.instantiate_target(scenes[0])
    reward_fn = make_reward_fn('ocm', task, target)
    pos, held, closed = _arrays(scenes)
    terms = markov.reward_terms(
        task, reward_fn, pos, np.stack([s.quaternions for s in scenes]),
        np.stack([s.ee_position for s in scenes]), np.stack([s.ee_quaternion for s in scenes]),
        held, closed)
    for b, s in enumerate(scenes[:200]):
        rows = []
        for mid in task.member_ids:
            if mid == 'ee':
                rows.append(list(s.ee_position) + list(s.ee_quaternion))
            else:
                i = s.object_ids.index(mid)
                rows.append(list(s.positions[i]) + list(s.quaternions[i]))
        resting = s.held is None and not s.gripper_closed
        expected = reward_fn(np.array(rows), resting)
        assert terms.reward[b] == expected.reward[0]
        assert terms.matched[b] == expected.matched[0]
        single = markov.scene_reward_terms(task, reward_fn, s)
        assert single.reward[0] == expected.reward[0]
