"""Task files: loading, schema validation, initial scenes and target instantiation."""

import copy
import dataclasses
import json
import math
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import yaml

from ocm_core import cell
from ocm_core.markov import fits_table
from ocm_core.task import (
    available_tasks,
    load_task,
    MemberSpec,
    ObjectSpec,
    PlacementModel,
    PlacementSpec,
    Task,
    task_from_dict,
    task_json_schema,
    TaskFile,
    tasks_dir,
    TaskValidationError,
)

#: Every field of the built-in tasks (and of two tasks that use every optional field) as
#: the hand-written loader gave them before the pydantic schema replaced it.
REFERENCE = Path(__file__).with_name('task_reference.json')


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
    # The model's one fits-into rule (markov.fits_table) on the task's sizes and holes.
    fits = fits_table(c.sizes, c.hole_sides)
    i = c.object_ids.index
    assert fits[i('red_cylinder'), i('red_holed_cube')]
    assert fits[i('blue_cylinder'), i('red_holed_cube')]       # any colour fits
    assert not fits[i('red_holed_cube'), i('red_cylinder')]
    assert not fits[i('red_cylinder'), i('green_cylinder')]
    assert not fits[i('yellow_block'), i('red_holed_cube')]    # a 5 cm cube is too wide
    raw = _raw_c()
    raw['objects'][3]['dimensions'] = {'radius': 0.02}          # red_cylinder, 4 cm wide
    fat = task_from_dict(raw)
    assert not fits_table(fat.sizes, fat.hole_sides)[i('red_cylinder'), i('red_holed_cube')]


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


def _raw_c():
    return yaml.safe_load((tasks_dir() / 'task_c.yaml').read_text())


def _set(d, path, value):
    keys = [int(k) if k.isdigit() else k for k in path.split('.')]
    for k in keys[:-1]:
        d = d[k]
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
    ('reward.linear.bogus', 1, 'reward.linear.bogus', "unknown field (allowed: ['step', "),
    ('objects.0.dimensions', {'radius': 0.1}, 'objects[0].dimensions.radius',
     "unknown field (allowed: ['edge'])"),
    ('objects.0.dimensions', {'edge': -1}, 'objects[0].dimensions.edge', 'must be > 0'),
    ('objects.0.rgba', [2, 0, 0, 1], 'objects[0].rgba[0]', 'must be <= 1, got 2'),
    ('objects.0.mass', float('nan'), 'objects[0].mass', 'expected a finite number, got nan'),
    ('objects.0.id', 'ee', 'objects[0].id', 'reserved for the end effector'),
    ('objects.0', 5, 'objects[0]', 'expected a mapping, got int'),
    ('distractors.1.shape', None, 'distractors[1].shape', 'expected a non-empty string'),
    ('objects', [], 'objects', 'expected a non-empty list of objects'),
    ('placement.max_attempts', 10**6, 'placement.max_attempts', 'must be <= 100000'),
    ('placement.max_attempts', 1.5, 'placement.max_attempts', 'expected an integer'),
    ('max_steps', True, 'max_steps', 'expected an integer, got bool True'),
    ('max_steps', 0, 'max_steps', 'must be > 0, got 0'),
    ('success.orientation_tolerance', float('inf'), 'success.orientation_tolerance',
     'expected a finite number, got inf'),
    ('description', 5, 'description', 'expected a string, got int 5'),
    ('target.members.yellow_cube.offset', [0, 0, 'a'],
     'target.members.yellow_cube.offset[2]', "expected a number, got str 'a'"),
    ('target.members.yellow_cube.quaternion', 'final', 'target.members.yellow_cube.quaternion',
     "expected 'initial' or a list of 4 numbers [w, x, y, z], got 'final'"),
    ('target.members.red_cube.anchor', 'now', 'target.members.red_cube.anchor',
     "expected 'initial', got 'now'"),
    ('target.members.red_cube', {'anchor': 'initial', 'offset': [0, 0, 0]},
     'target.members.red_cube', 'an anchored member takes neither offset nor quaternion'),
    ('target.members.yellow_cube', {'position': [0.5, 0, 0.1], 'offset': [0, 0, 0]},
     'target.members.yellow_cube.offset', 'offset needs relative_to'),
    ('target.members.yellow_cube.relative_to', 'yellow_cube',
     'target.members.yellow_cube.relative_to', 'a member cannot be relative to itself'),
    ('target.members', {'red_cube': {'anchor': 'initial'}}, 'target.members',
     'need the reference and at least one more member'),
    ('target.members', [], 'target.members', 'expected a mapping, got list'),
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
    assert msg == f'{f}: {err.value.field}: {err.value.problem}'
    assert err.value.field.startswith(field) and problem in err.value.problem
    assert '\n' not in msg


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
    assert s.top(blue) == pytest.approx(0.05)
    assert s.positions[blue, 2] - 0.5 * s.sizes[blue, 2] == pytest.approx(0.0)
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


def _json_ready(value):
    """The task record of tests/learner/task_reference.json: every field, tuples as lists."""
    if dataclasses.is_dataclass(value):
        return {f.name: _json_ready(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_json_ready(v) for v in value]
    assert value is None or isinstance(value, (str, bool, int, float)), type(value)
    return value


def _types(value):
    if dataclasses.is_dataclass(value):
        return {f.name: _types(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return ['tuple'] + [_types(v) for v in value]
    return type(value).__name__


def _record(task) -> dict:
    record = _json_ready(task)
    record['source'] = os.path.basename(task.source)
    record['_types'] = _types(task)
    scene = task.sample_initial_scene(np.random.default_rng(0))
    record['_derived'] = {
        'object_ids': list(task.object_ids), 'sizes': task.sizes.tolist(),
        'heights': task.heights.tolist(), 'hole_sides': task.hole_sides.tolist(),
        'member_ids': list(task.member_ids), 'member_indices': task.member_indices.tolist(),
        'scene_positions': scene.positions.tolist(),
        'scene_quaternions': scene.quaternions.tolist(),
        'target': task.instantiate_target(scene).poses.tolist(),
    }
    return record


def _same(record, expected):
    # JSON text: 1 and 1.0 differ, floats are exact, member order counts.
    return json.dumps(record, sort_keys=True) == json.dumps(expected, sort_keys=True)


@pytest.mark.parametrize('name', ['a', 'b', 'c', 'd'])
def test_built_in_tasks_load_exactly_as_before_the_schema(name):
    expected = json.loads(REFERENCE.read_text())['builtin'][name]
    task = load_task(name)
    assert task.source == str(tasks_dir() / f'task_{name}.yaml')
    assert _same(_record(task), expected), (_record(task), expected)


def test_every_optional_field_loads_exactly_as_before_the_schema():
    variants = json.loads(REFERENCE.read_text())['variants']
    assert variants
    for key, case in variants.items():
        task = task_from_dict(case['input'], source=f'{key}.yaml')
        assert _same(_record(task), case['loaded']), key


def test_task_and_its_parts_take_keywords_only_and_have_no_defaults():
    # The defaults of a task file live in one place, the schema (TaskFile).
    for cls in (Task, ObjectSpec, PlacementSpec, MemberSpec):
        for f in dataclasses.fields(cls):
            assert f.kw_only, (cls.__name__, f.name)
            assert f.default is dataclasses.MISSING, (cls.__name__, f.name)
            assert f.default_factory is dataclasses.MISSING, (cls.__name__, f.name)
    task = load_task('b')
    with pytest.raises(TypeError):
        Task(*[getattr(task, f.name) for f in dataclasses.fields(Task)])
    assert Task(**{f.name: getattr(task, f.name) for f in dataclasses.fields(Task)}) == task
    assert dataclasses.replace(task, max_steps=3).max_steps == 3


def test_omitted_fields_take_the_schema_defaults():
    raw = _raw_b()
    for key in ('description', 'distractors', 'terminate_on_success'):
        raw.pop(key, None)
    task = task_from_dict(raw)
    defaults = {k: f.default for k, f in TaskFile.model_fields.items() if not f.is_required()}
    assert defaults == {'description': '', 'distractors': [], 'terminate_on_success': True}
    assert (task.description, list(task.distractors), task.terminate_on_success) == (
        '', [], True)
    placement = PlacementModel.model_fields
    assert task.placement.yaw_range == placement['yaw_range'].default == 0.0
    assert task.placement.max_attempts == placement['max_attempts'].default == 2000
    assert task.spec('red_cube').mass == 0.075
    assert task.members[1].offset == (0.0, 0.0, 0.05) and task.members[0].offset == (0, 0, 0)


def test_json_schema_of_the_task_format_describes_the_files():
    schema = task_json_schema()
    assert schema['$schema'].endswith('2020-12/schema') and schema['type'] == 'object'
    assert set(schema['required']) == {'name', 'objects', 'placement', 'target', 'reward',
                                       'success', 'max_steps'}
    assert schema['additionalProperties'] is False
    assert set(schema['properties']) == set(TaskFile.model_fields)
    defs = schema['$defs']
    placement = defs['PlacementModel']['properties']
    assert placement['max_attempts']['default'] == 2000
    assert placement['max_attempts']['maximum'] == 100_000
    assert defs['ObjectModel']['properties']['mass']['default'] == 0.075
    assert defs['ObjectModel']['properties']['shape']['enum'] == ['cube', 'cylinder',
                                                                  'holed_cube']
    assert 'reserved for the end effector' in defs['ObjectModel']['properties']['id'][
        'description']
    assert defs['SuccessModel']['properties']['position_tolerance']['exclusiveMinimum'] == 0
    # Every shipped task uses only fields the schema names.
    for name in available_tasks():
        raw = yaml.safe_load((tasks_dir() / f'{name}.yaml').read_text())
        assert set(raw) <= set(schema['properties'])
        assert set(schema['required']) <= set(raw)
    # The command line prints the same schema.
    out = subprocess.run([sys.executable, '-m', 'ocm_core.task', '--schema'], check=True,
                         capture_output=True, text=True, timeout=60).stdout
    assert json.loads(out) == schema


def test_the_command_line_checks_task_files(tmp_path):
    bad = tmp_path / 'bad.yaml'
    raw = _raw_b()
    raw['max_steps'] = 'ten'
    bad.write_text(yaml.safe_dump(raw))
    run = subprocess.run([sys.executable, '-m', 'ocm_core.task', 'b', str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 1
    assert 'task_b.yaml: ok (task_b, 4 objects)' in run.stdout
    assert run.stderr.strip() == f"{bad}: max_steps: expected an integer, got str 'ten'"
