"""Task files named by a request are read only inside the allowed folders, and bounded.

`resolve_task_request` is the pure path logic the reward node's SetTask uses; `load_task`
(the user's own command line) stays unrestricted but shares the bounded reader and the
alias-free YAML parser.
"""
from __future__ import annotations

import os
from pathlib import Path
import time

import pytest
import yaml

from ocm_core.limits import MAX_ERROR_CHARS, MAX_NAME_CHARS, MAX_TASK_YAML_BYTES
from ocm_core.task import (
    load_allowed_task,
    load_task,
    parse_task_yaml,
    read_task_text,
    resolve_task_request,
    TaskPathError,
    tasks_dir,
    TaskValidationError,
)

SECRET = 'hunter2-planted-secret'


@pytest.fixture
def folders(tmp_path):
    """An allowed folder with a valid task and a broken one, and a secret outside it."""
    allowed = tmp_path / 'allowed'
    outside = tmp_path / 'outside'
    allowed.mkdir()
    outside.mkdir()
    good = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    good['name'] = 'my_stack'
    (allowed / 'mine.yaml').write_text(yaml.safe_dump(good))
    (allowed / 'sub').mkdir()
    (allowed / 'sub' / 'deep.yml').write_text(yaml.safe_dump(good))
    # A YAML error on the secret's line: PyYAML quotes that line in its message.
    for folder in (allowed, outside):
        (folder / 'broken.yaml').write_text(f'name: x\nobjects: [{SECRET}\n')
        (folder / 'keys.yaml').write_text(f'{SECRET}: 1\nother: 2\n')
    (outside / 'secret.yaml').write_text(f'name: {SECRET}\n')
    return allowed, outside


def _refused(task, dirs, match):
    with pytest.raises(TaskPathError, match=match) as err:
        resolve_task_request(task, dirs)
    assert SECRET not in str(err.value)
    return str(err.value)


def test_built_in_names_and_files_inside_allowed_folders_resolve(folders):
    allowed, _ = folders
    builtin = Path(os.path.realpath(tasks_dir()))
    assert resolve_task_request('b', [allowed]) == builtin / 'task_b.yaml'
    assert resolve_task_request('task_C', [allowed]) == builtin / 'task_c.yaml'
    assert resolve_task_request('task_d.yaml', []) == builtin / 'task_d.yaml'
    assert resolve_task_request(str(builtin / 'task_a.yaml'), []) == builtin / 'task_a.yaml'
    assert resolve_task_request(str(allowed / 'mine.yaml'), [allowed]) == \
        Path(os.path.realpath(allowed / 'mine.yaml'))
    # Relative paths are looked up in the allowed folders, not in the current directory.
    assert resolve_task_request('sub/deep.yml', [allowed]).name == 'deep.yml'
    assert resolve_task_request('sub/../mine.yaml', [allowed]).name == 'mine.yaml'
    assert load_allowed_task('mine.yaml', [allowed]).name == 'my_stack'


@pytest.mark.parametrize('task', [
    '/etc/passwd', '/etc/shadow', '/etc', '/', '/no/such/dir/x.yaml', '/dev/zero',
    '../outside/secret.yaml', '../../../../../../etc/passwd', 'sub/../../outside/keys.yaml',
    '/proc/self/environ', '/proc/self/cwd/secret.yaml',
])
def test_paths_outside_the_allowed_folders_are_not_allowed(folders, task):
    allowed, _ = folders
    message = _refused(task, [allowed], 'is not allowed: task files must lie in')
    assert message.startswith(f"'{task}' is not allowed")
    assert str(allowed) in message


def test_not_allowed_is_the_answer_whether_the_file_exists_or_not(folders):
    allowed, outside = folders
    there = _refused(str(outside / 'secret.yaml'), [allowed], 'not allowed')
    absent = _refused(str(outside / 'absent.yaml'), [allowed], 'not allowed')
    assert there.replace('secret', 'absent') == absent
    # Without outside in the allowed folders, its files are never opened.
    assert _refused(str(outside / 'broken.yaml'), [allowed], 'not allowed')
    assert _refused(str(outside / 'keys.yaml'), [allowed], 'not allowed')


def test_symlinks_out_of_an_allowed_folder_are_not_allowed(folders):
    allowed, outside = folders
    (allowed / 'link.yaml').symlink_to(outside / 'keys.yaml')
    (allowed / 'etc_link').symlink_to('/etc')
    (allowed / 'dangling.yaml').symlink_to(outside / 'absent.yaml')
    _refused('link.yaml', [allowed], 'not allowed')
    _refused(str(allowed / 'link.yaml'), [allowed], 'not allowed')
    _refused('etc_link/passwd.yaml', [allowed], 'not allowed')
    _refused('etc_link/passwd', [allowed], 'is not a task file')   # refused by its name
    _refused('dangling.yaml', [allowed], 'not allowed')
    # A symlink that stays inside is fine.
    (allowed / 'alias.yaml').symlink_to(allowed / 'mine.yaml')
    assert resolve_task_request('alias.yaml', [allowed]).name == 'mine.yaml'
    # An allowed folder that is itself a symlink: files inside it are inside.
    (allowed.parent / 'via_link').symlink_to(allowed)
    assert resolve_task_request(str(allowed.parent / 'via_link' / 'mine.yaml'),
                                [allowed.parent / 'via_link']).name == 'mine.yaml'


def test_clear_messages_for_no_task_unknown_names_and_non_task_files(folders):
    allowed, _ = folders
    empty = _refused('', [allowed], 'no task given: name a built-in task')
    assert 'a, b, c, d' in empty and str(allowed) in empty
    assert 'does not exist' not in _refused('   ', [], 'no task given')
    unknown = _refused('zz', [], "unknown task 'zz'; built-in tasks: a, b, c, d")
    assert '(none set)' in unknown
    _refused('.', [allowed], "'.' is not a task file: task files end in .yaml")
    _refused('sub', [allowed], 'unknown task')
    (allowed / 'notes.txt').write_text(SECRET)
    _refused('notes.txt', [allowed], 'is not a task file')
    (allowed / 'dir.yaml').mkdir()
    _refused('dir.yaml', [allowed], 'is not a regular file')
    os.mkfifo(allowed / 'fifo.yaml')
    _refused('fifo.yaml', [allowed], 'is not a regular file')
    missing = _refused('missing.yaml', [allowed], "task file 'missing.yaml' does not exist in")
    assert str(allowed) in missing
    _refused('x' * (MAX_NAME_CHARS + 1) + '.yaml', [allowed], 'characters long; the limit')
    _refused('a\0.yaml', [allowed], 'NUL')


def test_errors_inside_allowed_folders_stay_clear(folders):
    allowed, _ = folders
    with pytest.raises(TaskValidationError, match='invalid YAML') as err:
        load_allowed_task('broken.yaml', [allowed])
    assert str(os.path.realpath(allowed / 'broken.yaml')) in str(err.value)
    with pytest.raises(TaskValidationError, match='unknown field') as err:
        load_allowed_task('keys.yaml', [allowed])


def test_the_reader_refuses_devices_fifos_directories_and_big_files_without_blocking(tmp_path):
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)
    big = tmp_path / 'big.yaml'
    big.write_text('#' * (MAX_TASK_YAML_BYTES + 1))
    for path, problem in (('/dev/zero', 'not a regular file'), (fifo, 'not a regular file'),
                          (tmp_path, 'not a regular file'), (big, 'the limit is'),
                          (tmp_path / 'absent.yaml', 'No such file')):
        with pytest.raises(TaskPathError, match=problem):
            read_task_text(path)
    (tmp_path / 'latin1.yaml').write_bytes(b'name: caf\xe9\n')
    with pytest.raises(TaskValidationError, match='not UTF-8'):
        read_task_text(tmp_path / 'latin1.yaml')
    # The user's own command line: any path, but the same bounded reader.
    with pytest.raises(FileNotFoundError, match='not a task file'):
        load_task('/dev/zero')
    with pytest.raises(FileNotFoundError, match='not a task file'):
        load_task(str(fifo))
    with pytest.raises(TaskPathError, match='the limit is'):
        load_task(big)
    with pytest.raises(FileNotFoundError, match='no task given'):
        load_task('')


def _bomb(levels: int) -> str:
    """A few hundred bytes whose `name` expands to 9**levels strings (billion laughs)."""
    items = ['&l0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]']
    items += [f'&l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']' for i in range(1, levels)]
    return 'name: [' + ', '.join(items) + ']\n'


def test_yaml_bombs_deep_nesting_and_big_texts_are_refused_at_once():
    start = time.monotonic()
    with pytest.raises(TaskValidationError, match='anchors and aliases') as err:
        parse_task_yaml(_bomb(9), source='<request>')
    assert len(str(err.value)) < MAX_ERROR_CHARS + 200
    with pytest.raises(TaskValidationError, match='anchors and aliases'):
        parse_task_yaml('a: &x 1\nname: b\n')
    with pytest.raises(TaskValidationError, match='nested deeper than'):
        parse_task_yaml('name: ' + '[' * 5000 + ']' * 5000)
    with pytest.raises(TaskValidationError, match='the limit is 65536 bytes') as err:
        parse_task_yaml('name: ' + 'x' * (10 * 2**20))
    assert len(str(err.value)) < 200
    # Multi-byte characters count as bytes.
    with pytest.raises(TaskValidationError, match='limit'):
        parse_task_yaml('name: ' + '\u00e9' * (MAX_TASK_YAML_BYTES // 2 + 10))
    # All of the above is refused before any real work (generous bound, 2 cores shared).
    assert time.monotonic() - start < 10.0


def test_validation_messages_quote_request_values_briefly(tmp_path):
    raw = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    raw['name'] = 123
    raw['description'] = 'fine'
    raw['objects'][0]['shape'] = 'blob' * 10_000
    text = yaml.safe_dump(raw)
    with pytest.raises(TaskValidationError) as err:
        parse_task_yaml(text)
    assert 'expected a non-empty string, got 123' in str(err.value)
    raw['name'] = 'ok'
    with pytest.raises(TaskValidationError, match='unknown shape') as err:
        parse_task_yaml(yaml.safe_dump(raw))
    assert len(str(err.value)) < 400
    raw['objects'][0]['shape'] = 'cube'
    raw['name'] = 'n' * (MAX_NAME_CHARS + 1)
    with pytest.raises(TaskValidationError, match='name: the value is 257 characters'):
        parse_task_yaml(yaml.safe_dump(raw))
    raw['name'] = 'ok'
    raw['objects'] += [dict(raw['distractors'][0], id=f'extra_{i}') for i in range(70)]
    with pytest.raises(TaskValidationError, match='objects and distractors; the limit is 64'):
        parse_task_yaml(yaml.safe_dump(raw))


def test_infeasible_placement_is_refused_with_bounded_work():
    # Regression: 1 KB of YAML (max_attempts 100000, objects 0.3 m apart) kept the
    # load-time feasibility check busy for ~40 s, inside the reward node's SetTask. The
    # sampler now gives up after MAX_PLACEMENT_CANDIDATES draws in all.
    from ocm_core import task as task_module

    raw = yaml.safe_load((tasks_dir() / 'task_b.yaml').read_text())
    raw['placement'].update(max_attempts=100_000, min_separation=0.3)
    draws = 0
    real_uniform = None

    class CountingRng:
        def __init__(self, rng):
            self.rng = rng

        def uniform(self, *args, **kwargs):
            nonlocal draws
            draws += 1
            return real_uniform(*args, **kwargs)

    task = task_module.load_task('b')
    rng = task_module.np.random.default_rng(0)
    real_uniform = rng.uniform
    with pytest.raises(RuntimeError, match='could not place'):
        task_module.Task.sample_initial_scene(
            _with_placement(task, raw['placement']), CountingRng(rng))
    assert draws <= task_module.MAX_PLACEMENT_CANDIDATES
    with pytest.raises(TaskValidationError, match='cannot place'):
        parse_task_yaml(yaml.safe_dump(raw))


def _with_placement(task, placement):
    import dataclasses

    new = dataclasses.replace(task.placement, max_attempts=placement['max_attempts'],
                              min_separation=placement['min_separation'])
    return dataclasses.replace(task, placement=new)
