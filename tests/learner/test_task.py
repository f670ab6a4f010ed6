"""Task files: loading, schema validation, initial scenes and target instantiation."""

import copy
import math

import numpy as np
import pytest
import yaml

from ocm_core import cell
from ocm_core.task import (
    available_tasks,
    load_task,
    ObjectSpec,
    Task,
    task_from_dict,
    tasks_dir,
    TaskValidationError,
)


def test_shipped_tasks_are_found_by_every_name_form():
    assert {'task_a', 'task_b', 'task_c', 'task_d'} <= set(available_tasks())
    for letter in 'abcd':
        by_letter = load_task(letter)
        assert load_task(f'task_{letter}').name == by_letter.name == f'task_{letter}'
        assert load_task(tasks_dir() / f'task_{letter}.yaml').object_ids == by_letter.object_ids
    task = load_task('b')
    assert load_task(task) is task
    with pytest.raises(FileNotFoundError, match='task_a'):
        load_task('zz')


def test_paper_task_contents():
    a, b, c, d = (load_task(x) for x in 'abcd')
    assert a.max_steps == 40 and a.terminate_on_success is False
    assert a.member_ids == ('blue_cube', 'ee')
    assert b.member_ids == ('red_cube', 'yellow_cube') and b.terminate_on_success
    assert [o.shape for o in c.objects].count('cylinder') == 3
    assert [o.shape for o in c.objects].count('holed_cube') == 3
    assert d.member_ids == ('blue_cube', 'red_cube', 'yellow_cube', 'green_cube')
    for t in (a, b, c, d):
        assert len(t.distractors) >= 2
    assert (b.linear_step_reward, b.linear_success_reward) == (-1.0, 1.0)
    assert (c.linear_step_reward, c.linear_success_reward) == (-10.0, 10.0)
    assert (d.linear_step_reward, d.linear_success_reward) == (-20.0, 20.0)
    assert (a.linear_step_reward, a.linear_success_reward) == (-1.0, 1.0)


def test_object_dimensions_and_fit():
    c = load_task('c')
    cyl, hc = c.spec('red_cylinder'), c.spec('red_holed_cube')
    cube = load_task('b').spec('red_cube')
    assert cube.height == 0.05 and cube.size == (0.05, 0.05, 0.05)
    assert cube.footprint_radius == pytest.approx(0.05 / math.sqrt(2))
    assert cyl.radius == 0.015 and cyl.height == 0.05 and cyl.footprint_radius == 0.015
    assert hc.edge == 0.05 and hc.hole_side == 0.036 and hc.height == 0.05
    assert cyl.fits_into(hc)
    assert not cube.fits_into(hc) and not hc.fits_into(cyl) and not cyl.fits_into(cube)
    fat = ObjectSpec('fat', 'cylinder', 'red', (1, 0, 0, 1), radius=0.02)
    assert not fat.fits_into(hc)


@pytest.mark.parametrize('name', ['a', 'b', 'c', 'd'])
def test_initial_scenes_are_seeded_separated_reachable_and_resting(name):
    task = load_task(name)
    p = task.placement
    first = None
    for seed in range(30):
        s = task.sample_initial_scene(np.random.default_rng(seed)).validate()
        again = task.sample_initial_scene(np.random.default_rng(seed))
        np.testing.assert_array_equal(s.positions, again.positions)
        if first is None:
            first = s.positions
        xy = s.positions[:, :2]
        dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
        assert dist.min() >= p.min_separation
        r = np.hypot(xy[:, 0], xy[:, 1])
        assert np.all((r >= cell.REACH_RADIUS_MIN) & (r <= cell.REACH_RADIUS_MAX))
        assert np.all((xy[:, 0] >= p.x[0]) & (xy[:, 0] <= p.x[1]))
        assert np.all((xy[:, 1] >= p.y[0]) & (xy[:, 1] <= p.y[1]))
        np.testing.assert_allclose(s.positions[:, 2], cell.TABLE_Z + task.heights / 2)
        np.testing.assert_allclose(s.quaternions, [[1, 0, 0, 0]] * task.n_objects)
        np.testing.assert_allclose(s.ee_position, cell.HOME_EE_POSITION)
        np.testing.assert_allclose(s.ee_quaternion, cell.EE_DOWN_QUATERNION)
        assert not s.gripper_closed and s.held is None
        assert all(not s.blockers(i) for i in range(task.n_objects))
    assert not np.allclose(first, s.positions)


def test_home_is_reachable_and_out_of_the_placement_region():
    assert cell.reachable(cell.HOME_EE_POSITION)
    task = load_task('b')
    hx, hy, _ = cell.HOME_EE_POSITION
    p = task.placement
    assert not (p.x[0] <= hx <= p.x[1] and p.y[0] <= hy <= p.y[1])


def test_target_instantiation_follows_the_initial_scene():
    for name in 'abcd':
        task = load_task(name)
        s = task.sample_initial_scene(np.random.default_rng(7))
        tc = task.instantiate_target(s)
        assert tc.poses.shape == (len(task.member_ids), 7) and tc.reference == task.reference
        ref = s.positions[s.index(task.reference)]
        np.testing.assert_allclose(tc.poses[0, :3], ref)
    a = load_task('a')
    s = a.sample_initial_scene(np.random.default_rng(3))
    tc = a.instantiate_target(s)
    blue = s.positions[s.index('blue_cube')]
    np.testing.assert_allclose(tc.poses[1, :3], blue + [0, 0, 0.025 + cell.HOVER_HEIGHT])
    np.testing.assert_allclose(tc.poses[1, 3:], cell.EE_DOWN_QUATERNION)
    c = load_task('c')
    s = c.sample_initial_scene(np.random.default_rng(3))
    d = dict(zip(c.member_ids, c.instantiate_target(s).poses))
    for color in ('red', 'green', 'blue'):
        np.testing.assert_allclose(d[f'{color}_cylinder'][:3],
                                   s.positions[s.index(f'{color}_holed_cube')])
    dt = load_task('d')
    s = dt.sample_initial_scene(np.random.default_rng(3))
    z = dt.instantiate_target(s).poses[:, 2]
    np.testing.assert_allclose(z, [0.025, 0.075, 0.125, 0.175])
    assert dt.instantiate_target(s).as_dict()['red_cube'][3] == (1.0, 0.0, 0.0, 0.0)


def test_yaw_range_gives_z_rotations_within_range():
    raw = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    raw['placement']['yaw_range'] = 0.5
    task = task_from_dict(raw)
    s = task.sample_initial_scene(np.random.default_rng(0)).validate()
    yaw = 2 * np.arctan2(s.quaternions[:, 3], s.quaternions[:, 0])
    assert np.all(np.abs(yaw) <= 0.5) and np.any(np.abs(yaw) > 1e-3)
    np.testing.assert_allclose(s.quaternions[:, 1:3], 0.0)
    # Relative members keep their own initial orientation (skills keep the yaw).
    tc = task.instantiate_target(s)
    np.testing.assert_allclose(tc.poses[1, 3:], s.quaternions[s.index('yellow_cube')])


def _raw_b():
    return yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())


def _set(d, path, value):
    keys = path.split('.')
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d[k]
    if value is _DELETE:
        del d[keys[-1]]
    else:
        d[keys[-1]] = value


_DELETE = object()

BAD = [
    ('target.members.purple_cube', {'anchor': 'initial'}, 'target.members.purple_cube',
     'unknown object id'),
    ('target.members.yellow_cube.relative_to', 'nope', 'target.members.yellow_cube.relative_to',
     'unknown object id'),
    ('target.members.yellow_cube.quaternion', [1.0, 0.1, 0.0, 0.0],
     'target.members.yellow_cube.quaternion', 'not a unit quaternion'),
    ('target.members.yellow_cube.quaternion', [1.0, 0.0, 0.0],
     'target.members.yellow_cube.quaternion', 'expected 4 numbers'),
    ('max_steps', _DELETE, 'max_steps', 'missing required field'),
    ('reward.r_final', _DELETE, 'reward.r_final', 'missing required field'),
    ('max_steps', 'ten', 'max_steps', 'expected an integer'),
    ('success.position_tolerance', 'x', 'success.position_tolerance', 'expected a number'),
    ('terminate_on_success', 'yes', 'terminate_on_success', 'expected true or false'),
    ('objects.0.shape', 'sphere', 'objects[0].shape', 'unknown shape'),
    ('objects.0.color', 'octarine', 'objects[0].color', 'unknown colour'),
    ('objects.1.id', 'red_cube', 'objects[1].id', 'duplicate object id'),
    ('placement.min_separation', 0.02, 'placement.min_separation', 'overlap'),
    ('placement.min_separation', 0.35, 'placement', 'cannot place'),
    ('placement.x', [0.6, 0.85], 'placement', 'reach'),
    ('placement.x', [0.5, 0.4], 'placement.x', 'min < max'),
    ('target.reference', 'green_block', 'target.reference', 'not one of the members'),
    ('target.members.red_cube', {'relative_to': 'yellow_cube'},
     'target.members', 'cycle'),
    ('target.members.yellow_cube.anchor', 'initial', 'target.members.yellow_cube',
     'exactly one of'),
    ('bogus', 1, 'bogus', 'unknown field'),
]


@pytest.mark.parametrize('path,value,field,problem', BAD, ids=[b[0] + ':' + b[3] for b in BAD])
def test_validation_errors_name_file_field_and_problem(tmp_path, path, value, field, problem):
    raw = copy.deepcopy(_raw_b())
    _set(raw, path, value)
    f = tmp_path / 'my_task.yaml'
    f.write_text(yaml.safe_dump(raw))
    with pytest.raises(TaskValidationError) as err:
        load_task(f)
    msg = str(err.value)
    assert str(f) in msg and field in msg and problem in msg, msg
    assert err.value.file == str(f)


def test_invalid_yaml_and_non_mapping(tmp_path):
    f = tmp_path / 't.yaml'
    f.write_text('name: [unclosed')
    with pytest.raises(TaskValidationError, match='invalid YAML'):
        load_task(f)
    f.write_text('- 1\n- 2\n')
    with pytest.raises(TaskValidationError, match='expected a mapping'):
        load_task(f)


def test_user_task_round_trip(tmp_path):
    raw = _raw_b()
    raw['name'] = 'my_stack'
    raw['objects'].append({'id': 'tall', 'shape': 'cylinder', 'color': 'white',
                           'dimensions': {'radius': 0.012, 'height': 0.08}})
    f = tmp_path / 'my_stack.yaml'
    f.write_text(yaml.safe_dump(raw, sort_keys=False))
    task = load_task(str(f))
    assert isinstance(task, Task) and task.name == 'my_stack' and task.n_objects == 5
    assert task.spec('tall').height == 0.08
    assert task.object_ids[:3] == ('red_cube', 'yellow_cube', 'tall')


def test_scene_observation_support_and_validation():
    from ocm_core.scene import Scene
    task = load_task('d')
    s = task.sample_initial_scene(np.random.default_rng(0))
    obs = s.observation()
    n = task.n_objects
    assert obs.shape == (7 * n + 8,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:7 * (n + 1)].reshape(n + 1, 7), s.member_poses(),
                               rtol=1e-6)
    blue, red = s.index('blue_cube'), s.index('red_cube')
    assert s.top(blue) == pytest.approx(0.05) and s.bottom(blue) == pytest.approx(0.0)
    s2 = s.copy()
    s2.positions[red] = s.positions[blue] + [0.01, -0.02, 0.05]   # resting, off-centre
    assert s2.objects_on_top_of(blue) == [red] and s2.blockers(blue) == [red]
    assert s.objects_on_top_of(blue) == []                        # copy is independent
    assert s2.blocked()[blue] and not s2.blocked()[red]
    s2.positions[red, 0] += 0.02                                  # beyond the half size
    assert s2.objects_on_top_of(blue) == []
    s2.positions[red] = s.positions[blue] + [0, 0, 0.07]          # 2 cm gap: not resting
    assert s2.objects_on_top_of(blue) == []
    assert Scene.from_dict(s.to_dict()).observation().tolist() == obs.tolist()
    for field, value, msg in (('positions', np.full((n, 3), np.nan), 'NaN'),
                              ('quaternions', np.zeros((n, 3)), 'shape'),
                              ('ee_quaternion', np.array([1.0, 1.0, 0.0, 0.0]), 'unit')):
        bad = s.copy()
        setattr(bad, field, value)
        with pytest.raises(ValueError, match=msg) as err:
            bad.validate()
        assert field in str(err.value)
    bad = s.copy()
    bad.held = 1
    with pytest.raises(ValueError, match='gripper is open'):
        bad.validate()
    bad.held = 99
    bad.gripper_closed = True
    with pytest.raises(ValueError, match='out of range'):
        bad.validate()
