"""`msg_to_scene` checks a whole scene in a few vectorised tests and only walks the fields
one by one (`_explained_scene`) to name a bad one: both must give the same Scene, to the
bit, and the same error message."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip('ocm_interfaces')

from ocm_core.task import load_task  # noqa: E402
from ocm_ros import msg_conversions as conv  # noqa: E402

ARRAYS = ('positions', 'quaternions', 'ee_position', 'ee_quaternion', 'sizes', 'hole_sides')
SPECIALS = (float('nan'), float('inf'), -float('inf'), 0.0, -0.0, 1e9, -10.0, 10.0, 0.5,
            2.0, 0.25, 0.2500001, 0.3, 1.9999999, 2.0000001, 0.4999999, 1e-300)


def _field_by_field(msg):
    """The per-field path, with the id and held checks msg_to_scene makes first."""
    ids = conv._check_ids(msg.objects)
    held = ids.index(msg.held_object_id) if msg.held_object_id in ids else None
    return conv._explained_scene(msg, ids, held)


def _outcome(convert, msg):
    try:
        return 'ok', convert(msg)
    except conv.SceneConversionError as err:
        return 'error', str(err)


def _assert_same(fast, slow):
    assert fast[0] == slow[0], (fast, slow)
    if fast[0] == 'error':
        assert fast[1] == slow[1]
        return
    a, b = fast[1], slow[1]
    assert (a.object_ids, a.held, a.gripper_closed) == (b.object_ids, b.held, b.gripper_closed)
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f'{name}: {x} != {y}'


def _mutated_messages(rng, count):
    """SceneState messages of every task, some with task sizes given, with 0..3 fields
    set to odd or invalid values (poses, quaternions, sizes, hole sides, ids, holding)."""
    tasks = [load_task(name) for name in 'abcd']
    for _ in range(count):
        task = tasks[rng.integers(len(tasks))]
        scene = task.sample_initial_scene(rng)
        msg = conv.scene_to_msg(scene, episode=1, world_id='w')
        if rng.random() < 0.5:
            for obj, size in zip(msg.objects, scene.sizes):
                obj.size.x, obj.size.y, obj.size.z = (float(v) for v in size)
        for _ in range(rng.integers(0, 4)):
            obj = msg.objects[rng.integers(len(msg.objects))]
            value = (SPECIALS[rng.integers(len(SPECIALS))] if rng.random() < 0.7
                     else float(rng.normal()))
            kind = rng.integers(8)
            if kind == 0:
                setattr(obj.pose.position, 'xyz'[rng.integers(3)], value)
            elif kind == 1:
                setattr(obj.pose.orientation, 'wxyz'[rng.integers(4)], value)
            elif kind == 2:
                setattr(obj.size, 'xyz'[rng.integers(3)], abs(value))
            elif kind == 3:
                obj.hole_side = value
            elif kind == 4:
                setattr(msg.ee_pose.position, 'xyz'[rng.integers(3)], value)
            elif kind == 5:
                setattr(msg.ee_pose.orientation, 'wxyz'[rng.integers(4)], value)
            elif kind == 6:
                q = obj.pose.orientation
                q.w = q.x = q.y = q.z = 0.0
            else:
                msg.held_object_id = msg.objects[0].id
                msg.gripper_closed = bool(rng.random() < 0.5)
        yield msg


def test_the_vectorised_checks_agree_with_the_field_by_field_checks():
    outcomes = {'ok': 0, 'error': 0}
    for msg in _mutated_messages(np.random.default_rng(7), 1500):
        fast = _outcome(conv.msg_to_scene, msg)
        _assert_same(fast, _outcome(_field_by_field, msg))
        outcomes[fast[0]] += 1
    assert min(outcomes.values()) > 300, outcomes  # both paths well exercised


def test_a_scene_with_default_quaternions_and_sizes_converts_to_identity_and_task_sizes():
    task = load_task('b')
    msg = conv.scene_to_msg(task.sample_initial_scene(np.random.default_rng(1)))
    for obj in msg.objects:
        q = obj.pose.orientation
        q.w = q.x = q.y = q.z = 0.0
        obj.size.x = obj.size.y = obj.size.z = 0.0
    scene = conv.msg_to_scene(msg)
    identity = np.tile([1.0, 0.0, 0.0, 0.0], (len(msg.objects), 1))
    assert np.array_equal(scene.quaternions, identity)
    default = conv.Scene(scene.object_ids, scene.positions, scene.quaternions,
                         scene.ee_position, scene.ee_quaternion)
    assert np.array_equal(scene.sizes, default.sizes)
