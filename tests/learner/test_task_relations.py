"""Targets written as relations (on_top_of, inside, towers, ee_over), the load-time
refusal of targets the skills cannot produce, YAML's `on:` key, the default budget and
the example user tasks of docs/examples/tasks (issue 12)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from ocm_core import cell
from ocm_core.markov import PICK, PLACE
from ocm_core.planner import optimal_plan, plan_steps, UnproducibleTargetError
from ocm_core.task import (
    default_episodes,
    load_task,
    parse_task_yaml,
    task_from_dict,
    tasks_dir,
    TaskValidationError,
)
from ocm_learner.envs import ManipulationEnv
from ocm_learner.rollouts import run_plan

EXAMPLES = Path(__file__).resolve().parents[2] / 'docs' / 'examples' / 'tasks'

#: The built-in targets written as relations: they must compile to the very same task.
RELATION_FORMS = {
    'a': {'ee_over': 'blue_cube'},
    'b': {'on_top_of': {'yellow_cube': 'red_cube'}},
    'c': {'inside': {'red_cylinder': 'red_holed_cube', 'green_cylinder': 'green_holed_cube',
                     'blue_cylinder': 'blue_holed_cube'}},
    'd': {'towers': [['blue_cube', 'red_cube', 'yellow_cube', 'green_cube']]},
}


def _raw(name):
    return yaml.safe_load((tasks_dir() / f'task_{name}.yaml').read_text())


def _with_target(name, target):
    raw = _raw(name)
    raw['target'] = target
    return raw


def _load(raw, tmp_path, text=None):
    """Load a task the way a user does: a file through load_task."""
    f = tmp_path / 'user_task.yaml'
    f.write_text(text if text is not None else yaml.safe_dump(raw, sort_keys=False))
    return load_task(f), f


@pytest.mark.parametrize('name', sorted(RELATION_FORMS))
def test_relations_compile_to_the_hand_written_offsets_of_the_built_ins(name, tmp_path):
    built_in = load_task(name)
    task, f = _load(_with_target(name, RELATION_FORMS[name]), tmp_path)
    assert task.source == str(f)
    # Every field, member order and offset included (floats exact): the same task.
    assert dataclasses.replace(task, source=built_in.source) == built_in
    assert optimal_plan(task) == optimal_plan(built_in)
    scene = built_in.sample_initial_scene(np.random.default_rng(5))
    np.testing.assert_array_equal(task.instantiate_target(scene).poses,
                                  built_in.instantiate_target(scene).poses)


def test_relations_give_the_offsets_the_skills_produce_for_any_size(tmp_path):
    raw = _with_target('c', {'inside': {'red_cylinder': 'red_holed_cube'},
                             'on_top_of': {'yellow_block': 'green_holed_cube'},
                             'towers': [['orange_block', 'green_cylinder', 'blue_cylinder']]})
    raw['objects'][0]['dimensions'] = {'edge': 0.07, 'hole_side': 0.04}    # red_holed_cube
    raw['objects'][3]['dimensions'] = {'height': 0.03}                      # red_cylinder
    raw['placement']['min_separation'] = 0.1
    task, _ = _load(raw, tmp_path)
    m = {s.id: s for s in task.members}
    assert m['red_cylinder'].offset == (0.0, 0.0, 0.015 - 0.035)       # bottoms level
    assert m['yellow_block'].offset == (0.0, 0.0, 0.05)                # on the ring
    assert m['green_cylinder'].relative_to == 'orange_block'
    assert m['blue_cylinder'].offset == (0.0, 0.0, 0.05)
    # Bases no relation places stay where they start, listed first; reference: first.
    assert task.member_ids[:3] == ('red_holed_cube', 'green_holed_cube', 'orange_block')
    assert task.reference == 'red_holed_cube'
    assert all(m[i].anchor == 'initial' for i in task.member_ids[:3])
    env = ManipulationEnv(task, backend='abstract')
    for seed in range(5):
        assert run_plan(env, optimal_plan(task), seed=seed)['success'], seed


def test_relations_mix_with_the_offset_form_and_take_a_reference(tmp_path):
    raw = _with_target('d', {'reference': 'red_cube',
                             'members': {'blue_cube': {'anchor': 'initial'}},
                             'on_top_of': {'red_cube': 'blue_cube'},
                             'towers': [['red_cube', 'yellow_cube', 'green_cube']]})
    task, _ = _load(raw, tmp_path)
    assert task.member_ids == ('red_cube', 'blue_cube', 'yellow_cube', 'green_cube')
    assert optimal_plan(task) == optimal_plan('d')


YAML_ON = """
target:
  on: {yellow_cube: red_cube}
"""


def _b_text_with_target(target_text):
    text = (tasks_dir() / 'task_b.yaml').read_text()
    return text[:text.index('target:')] + target_text.lstrip('\n') + text[text.index('reward:'):]


def test_the_yaml_key_on_is_read_as_the_word(tmp_path):
    # YAML 1.1 reads a plain `on` as true; the task loader reads keys as names.
    text = _b_text_with_target(YAML_ON)
    assert True in yaml.safe_load(text)['target']
    task, _ = _load(None, tmp_path, text)
    assert dataclasses.replace(task, source=load_task('b').source) == load_task('b')
    quoted = _b_text_with_target("target:\n  'on': {yellow_cube: red_cube}\n")
    assert parse_task_yaml(quoted).members == load_task('b').members
    both = _b_text_with_target('target:\n  on: {yellow_cube: red_cube}\n'
                               '  on_top_of: {green_block: blue_block}\n')
    with pytest.raises(TaskValidationError, match='target.on: give on or on_top_of, not both'):
        parse_task_yaml(both)
    # Values keep YAML's booleans.
    off = (tasks_dir() / 'task_a.yaml').read_text().replace('terminate_on_success: false',
                                                            'terminate_on_success: off')
    assert parse_task_yaml(off).terminate_on_success is False


def test_a_boolean_key_from_another_parser_gets_a_clear_error():
    raw = yaml.safe_load(_b_text_with_target(YAML_ON))        # {True: {...}}
    with pytest.raises(TaskValidationError) as err:
        task_from_dict(raw)
    assert err.value.field == 'target.on'
    assert 'boolean' in err.value.problem and 'on_top_of' in err.value.problem
    assert "'on'" in err.value.problem


#: (task, target, field, words of the reason): each the skills cannot produce.
IMPOSSIBLE = [
    ('b', {'reference': 'red_cube', 'members': {
        'red_cube': {'anchor': 'initial'},
        'yellow_cube': {'relative_to': 'red_cube', 'offset': [0.05, 0.0, 0.0]}}},
     'target.members.yellow_cube', 'a block beside another, or floating'),
    ('b', {'reference': 'red_cube', 'members': {
        'red_cube': {'anchor': 'initial'},
        'yellow_cube': {'relative_to': 'red_cube', 'offset': [0.0, 0.0, 0.12]}}},
     'target.members.yellow_cube', 'puts yellow_cube on top of it, at offset [0, 0, 0.05]'),
    ('b', {'reference': 'red_cube', 'members': {
        'red_cube': {'anchor': 'initial'}, 'yellow_cube': {'position': [0.5, 0.0, 0.075]}}},
     'target.members.yellow_cube', 'an absolute target position'),
    ('b', {'reference': 'red_cube', 'members': {
        'red_cube': {'anchor': 'initial'},
        'yellow_cube': {'relative_to': 'ee', 'offset': [0.0, 0.0, -0.025]}}},
     'target.members.yellow_cube', 'relative to the end effector'),
    ('b', {'reference': 'red_cube', 'members': {
        'red_cube': {'anchor': 'initial'},
        'yellow_cube': {'relative_to': 'red_cube', 'offset': [0.0, 0.0, 0.05],
                        'quaternion': [0.7071068, 0.0, 0.0, 0.7071068]}}},
     'target.members.yellow_cube', 'never rotate an object'),
    ('b', {'on_top_of': {'yellow_cube': 'red_cube', 'green_block': 'red_cube'}},
     'target.on_top_of.green_block', 'red_cube already carries yellow_cube'),
    ('b', {'inside': {'yellow_cube': 'red_cube'}},
     'target.inside.yellow_cube', 'does not fit into the hole (red_cube has no hole)'),
    ('c', {'on_top_of': {'red_cylinder': 'red_holed_cube'}},
     'target.on_top_of.red_cylinder', 'into its hole, at offset [0, 0, 0] (not on top'),
    ('c', {'inside': {'yellow_block': 'red_holed_cube'}},
     'target.inside.yellow_block', 'yellow_block is 0.05 m wide and needs a hole of at '
     'least 0.052 m; the hole of red_holed_cube is 0.036 m'),
    ('c', {'on_top_of': {'red_holed_cube': 'yellow_block'}},
     'target.on_top_of.red_holed_cube', 'a holed cube cannot be picked'),
    ('c', {'inside': {'red_cylinder': 'red_holed_cube', 'green_cylinder': 'red_holed_cube'}},
     'target.inside.green_cylinder', 'red_holed_cube already carries red_cylinder'),
    ('c', {'inside': {'red_cylinder': 'red_holed_cube'},
           'on_top_of': {'yellow_block': 'red_holed_cube'}},
     'target.on_top_of.yellow_block', 'red_holed_cube already carries'),
    ('a', {'reference': 'blue_cube', 'members': {
        'blue_cube': {'anchor': 'initial'},
        'ee': {'relative_to': 'blue_cube', 'offset': [0.0, 0.0, 0.2]}}},
     'target.members.ee', 'the EE stops over an object only at its hover pose'),
    ('a', {'reference': 'blue_cube', 'members': {
        'blue_cube': {'anchor': 'initial'}, 'ee': {'position': [0.5, 0.0, 0.3]}}},
     'target.members.ee', 'an absolute EE position'),
    ('a', {'reference': 'blue_cube', 'members': {
        'blue_cube': {'anchor': 'initial'},
        'ee': {'relative_to': 'blue_cube', 'offset': [0.0, 0.0, 0.125],
               'quaternion': [1.0, 0.0, 0.0, 0.0]}}},
     'target.members.ee', 'pointing down'),
    # move(blue_cube) is refused under a two-block stack: found by replaying the plan.
    ('d', {'towers': [['blue_cube', 'red_cube', 'yellow_cube']], 'ee_over': 'blue_cube'},
     'target.ee_over', 'the skills cannot build it: move(blue_cube): something rests on'),
    # Offsets each within tolerance that add up along the chain to more than it.
    ('d', {'reference': 'blue_cube', 'members': {
        'blue_cube': {'anchor': 'initial'},
        'red_cube': {'relative_to': 'blue_cube', 'offset': [0.0, 0.0, 0.06]},
        'yellow_cube': {'relative_to': 'red_cube', 'offset': [0.0, 0.0, 0.06]}}},
     'target.members.yellow_cube', 'the offsets add up'),
]


@pytest.mark.parametrize('name,target,field,reason', IMPOSSIBLE,
                         ids=[f'{i}:{c[2]}' for i, c in enumerate(IMPOSSIBLE)])
def test_targets_the_skills_cannot_produce_are_refused_at_load(tmp_path, name, target, field,
                                                                reason):
    raw = _with_target(name, target)
    with pytest.raises(TaskValidationError) as err:
        _load(raw, tmp_path)
    assert err.value.field == field, str(err.value)
    assert reason in err.value.problem, str(err.value)
    assert str(tmp_path / 'user_task.yaml') in str(err.value) and '\n' not in str(err.value)
    # The schema alone accepts it; the planner refuses it with the member and the reason.
    task = task_from_dict(raw)
    with pytest.raises(ValueError, match='member') as err:
        optimal_plan(task)
    assert isinstance(err.value, UnproducibleTargetError) and err.value.member in field
    assert reason in err.value.reason


def test_a_tower_too_tall_for_the_reach_is_refused(tmp_path):
    raw = _raw('d')
    raw['objects'] += [{'id': f'cube_{i}', 'shape': 'cube', 'color': 'white'}
                       for i in range(4)]
    ids = [o['id'] for o in raw['objects']]
    raw['target'] = {'towers': [ids[:7]]}
    with pytest.raises(TaskValidationError) as err:
        _load(raw, tmp_path)
    assert err.value.field == 'target.towers[0][6]'
    assert 'too tall to build everywhere in the placement region' in err.value.problem
    assert 'place(cube_1) holding cube_2' in err.value.problem
    raw['target'] = {'towers': [ids[:6]]}                       # one block less: fine
    task, _ = _load(raw, tmp_path)
    env = ManipulationEnv(task, backend='abstract')
    for seed in range(5):
        assert run_plan(env, optimal_plan(task), seed=seed)['success'], seed


def test_the_ee_at_home_is_produced_by_arm_init(tmp_path):
    raw = _with_target('b', {'reference': 'red_cube', 'members': {
        'red_cube': {'anchor': 'initial'},
        'yellow_cube': {'relative_to': 'red_cube', 'offset': [0.0, 0.0, 0.05]},
        'ee': {'position': list(cell.HOME_EE_POSITION)}}})
    task, _ = _load(raw, tmp_path)
    plan = optimal_plan(task)
    assert [s for s, _ in plan] == [PICK, PLACE, 0]
    env = ManipulationEnv(task, backend='abstract')
    assert all(run_plan(env, plan, seed=s)['success'] for s in range(5))


def test_matching_compares_vectors_to_the_reference_only():
    """docs/tasks.md: `anchor: initial` sets where the target is taken from; matching
    compares each member's vector to the reference, so task b also succeeds with red
    carried onto a distractor first and yellow on top of it."""
    task = load_task('b')
    i = task.index
    env = ManipulationEnv(task, backend='abstract')
    plan = [(PICK, i('red_cube')), (PLACE, i('green_block')),
            (PICK, i('yellow_cube')), (PLACE, i('red_cube'))]
    out = run_plan(env, plan, seed=0)
    assert out['success'] and out['length'] == 4
    assert [info['success'] for info in out['infos']] == [False, False, False, True]


def test_the_planner_raises_where_no_plan_exists():
    # Regression: a "beside" offset loaded silently and the planner emitted a plan that
    # never succeeds; its docstring promised a ValueError.
    raw = _with_target('b', IMPOSSIBLE[0][1])
    with pytest.raises(ValueError, match="member 'yellow_cube'.*beside"):
        optimal_plan(task_from_dict(raw))
    with pytest.raises(ValueError, match='absolute'):
        plan_steps(task_from_dict(_with_target('b', IMPOSSIBLE[2][1])))


def test_default_episodes_scale_with_the_target_members():
    assert [default_episodes(x) for x in 'abcd'] == [1000, 1000, 5000, 3000]
    assert default_episodes(load_task('d')) == 1000 * (len(load_task('d').members) - 1)
    assert default_episodes(EXAMPLES / 'tower_among_distractors.yaml') == 2000


EXAMPLE_FILES = sorted(EXAMPLES.glob('*.yaml'))


def test_there_are_examples_with_more_objects_than_the_built_ins():
    most = max(load_task(x).n_objects for x in 'abcd')
    assert len(EXAMPLE_FILES) >= 2
    assert all(load_task(f).n_objects > most for f in EXAMPLE_FILES)


@pytest.mark.parametrize('path', EXAMPLE_FILES, ids=[p.stem for p in EXAMPLE_FILES])
def test_example_tasks_load_and_their_plans_succeed_in_the_abstract_env(path):
    task = load_task(path)
    plan = optimal_plan(task)
    assert len(plan) == 2 * sum(m.anchor is None for m in task.members)
    env = ManipulationEnv(task, backend='abstract')
    for seed in range(10):
        out = run_plan(env, plan, seed=seed)
        assert out['success'] and out['length'] == len(plan), seed
        assert all(info['outcome'] == 0 for info in out['infos'])
        assert out['infos'][-1]['base_reward'] == task.r_final


def test_the_command_line_checks_relations_and_refuses_what_the_skills_cannot_do(tmp_path):
    # `python -m ocm_core.task` runs the module as __main__: the check must still use the
    # package's one Task class (the planner's isinstance), not a second copy.
    import subprocess
    import sys

    bad = tmp_path / 'beside.yaml'
    bad.write_text(yaml.safe_dump(_with_target('b', IMPOSSIBLE[0][1])))
    run = subprocess.run([sys.executable, '-m', 'ocm_core.task', str(EXAMPLE_FILES[0]),
                          str(bad)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr
    assert f'{EXAMPLE_FILES[0]}: ok' in run.stdout
    assert run.stderr.strip() == (f'{bad}: target.members.yellow_cube: '
                                  + load_error(bad)), run.stderr
    assert 'Traceback' not in run.stderr


def load_error(path) -> str:
    with pytest.raises(TaskValidationError) as err:
        load_task(path)
    return err.value.problem
