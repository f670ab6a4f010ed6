"""Conversions between the core `Scene` (numpy, wxyz) and `ocm_interfaces` messages.

Message types are imported lazily so the module imports without a built workspace; it
needs no rclpy. geometry_msgs quaternions have named fields, so the (w, x, y, z) order of
the cores is kept explicit here, at the boundary.
"""
from __future__ import annotations

import math

import numpy as np

from ocm_core.limits import (
    check_finite,
    check_name,
    clip_text,
    MAX_ABS_POSITION_M,
    MAX_NAME_CHARS,
    MAX_OBJECT_SIZE_M,
    MAX_OBJECTS,
    QUATERNION_NORM_RANGE,
)
from ocm_core.scene import Scene


class SceneConversionError(ValueError):
    """A SceneState message cannot be turned into a valid Scene."""


def pose_to_arrays(pose) -> tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/Pose -> (position (3,), quaternion wxyz (4,))."""
    p, q = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([q.w, q.x, q.y, q.z])


def arrays_to_pose(position, quaternion):
    """(position (3,), quaternion wxyz (4,)) -> geometry_msgs/Pose."""
    from geometry_msgs.msg import Pose

    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    (pose.orientation.w, pose.orientation.x, pose.orientation.y,
     pose.orientation.z) = (float(v) for v in quaternion)
    return pose


def scene_to_msg(scene: Scene, shapes=None, colors=None, frame_id: str = 'base_link',
                 stamp=None, episode: int = 0, world_id: str = '', commands_done: int = 0):
    """Scene -> ocm_interfaces/SceneState. ``shapes``/``colors`` map object id -> name;
    ``episode`` is the world's reset counter, ``world_id`` the publishing world's id,
    ``commands_done`` the arm commands the world had completed (0: not counted)."""
    from ocm_interfaces.msg import ObjectState, SceneState

    msg = SceneState()
    msg.episode = int(episode)
    msg.world_id = str(world_id)
    msg.commands_done = int(commands_done)
    msg.header.frame_id = frame_id
    if stamp is not None:
        msg.header.stamp = stamp
    for i, object_id in enumerate(scene.object_ids):
        obj = ObjectState()
        obj.id = object_id
        obj.shape = (shapes or {}).get(object_id, '')
        obj.color = (colors or {}).get(object_id, '')
        obj.size.x, obj.size.y, obj.size.z = (float(v) for v in scene.sizes[i])
        obj.hole_side = float(scene.hole_sides[i])
        obj.pose = arrays_to_pose(scene.positions[i], scene.quaternions[i])
        msg.objects.append(obj)
    msg.ee_pose = arrays_to_pose(scene.ee_position, scene.ee_quaternion)
    msg.gripper_closed = bool(scene.gripper_closed)
    msg.held_object_id = '' if scene.held is None else scene.object_ids[scene.held]
    return msg


def _checked_quaternion(q: np.ndarray, what: str) -> np.ndarray:
    """A unit quaternion from a message's: all zero (the message default) is identity, a
    norm in QUATERNION_NORM_RANGE is normalised, anything else refused."""
    if not np.all(np.isfinite(q)):
        raise SceneConversionError(f'{what} contains NaN or inf: {q.tolist()}')
    norm = float(np.linalg.norm(q))
    if norm == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    low, high = QUATERNION_NORM_RANGE
    if not low <= norm <= high:
        raise SceneConversionError(f'{what} is not a rotation: norm {norm:.6g}, expected a '
                                   f'unit quaternion (norms in [{low}, {high}] are normalised)')
    return q / norm


def _checked_position(p: np.ndarray, what: str) -> np.ndarray:
    for axis, value in zip('xyz', p):
        if not math.isfinite(value):
            raise SceneConversionError(f'{what}.{axis} contains NaN or inf: {value}')
        reason = check_finite(float(value), f'{what}.{axis}', -MAX_ABS_POSITION_M,
                              MAX_ABS_POSITION_M)
        if reason is not None:
            raise SceneConversionError(f'{reason} m: outside the workspace by far')
    return p


def unconfirmed_scene(msg) -> str | None:
    """Why the poses of SceneState ``msg`` are not all confirmed by the camera now (the
    perception node flags stale data, and lists missing objects with their last poses),
    or None: the one rule of what a skill may plan on and a learner may learn from."""
    if msg.stale:
        return ("stale: no fresh detection within the perception node's stale_after_s")
    if len(msg.missing_object_ids):
        missing = [clip_text(i) for i in list(msg.missing_object_ids)[:12]]
        return f'the camera does not see {missing}'
    return None


def msg_to_scene(msg) -> Scene:
    """ocm_interfaces/SceneState -> a validated Scene; SceneConversionError when invalid.

    Checked, with a message that names the field: 1..MAX_OBJECTS objects with unique,
    non-empty ids of at most MAX_NAME_CHARS characters; finite positions within
    MAX_ABS_POSITION_M of the base on every axis; sizes all zero (the message default:
    task sizes) or all in (0, MAX_OBJECT_SIZE_M]; hole sides in [0, MAX_OBJECT_SIZE_M];
    quaternions all zero (identity) or of a norm in QUATERNION_NORM_RANGE (normalised);
    a held object that is one of the objects. Echoed values are clipped.

    Every number is read once into one array and checked in a few vectorised tests (the
    reward node converts a scene per request); only a scene that fails one of them goes
    through the per-field checks (`_explained_scene`), which name the first bad field.
    """
    objects = msg.objects
    if not objects:
        raise SceneConversionError('scene has no objects')
    if len(objects) > MAX_OBJECTS:
        raise SceneConversionError(f'scene has {len(objects)} objects; the limit is '
                                   f'{MAX_OBJECTS}')
    ids = [obj.id for obj in objects]
    if (len(set(ids)) != len(ids) or not all(ids)
            or any(len(i) > MAX_NAME_CHARS or '\0' in i for i in ids)):
        _check_ids(objects)  # raises, naming the first bad id
    held = None
    if msg.held_object_id:
        if msg.held_object_id not in ids:
            raise SceneConversionError(
                f'held_object_id {clip_text(msg.held_object_id)} is not one of the objects '
                f'{clip_text(ids, 200)}')
        held = ids.index(msg.held_object_id)
    # (N + 1, 11): x y z, w qx qy qz, size x y z, hole side; the last row is the ee pose.
    values = np.array([_object_row(obj) for obj in objects] + [_pose_row(msg.ee_pose)],
                      dtype=np.float64)
    poses, sizes, hole_sides = values[:, :7], values[:-1, 7:10], values[:-1, 10]
    norms = np.sqrt(np.einsum('ij,ij->i', poses[:, 3:], poses[:, 3:]))
    low, high = QUATERNION_NORM_RANGE
    sized = bool(sizes.any())  # all zero: the task sizes
    if not (np.isfinite(values).all()
            and (np.abs(poses[:, :3]) <= MAX_ABS_POSITION_M).all()
            and ((norms == 0.0) | ((norms >= low) & (norms <= high))).all()
            and (not sized or ((sizes > 0.0) & (sizes <= MAX_OBJECT_SIZE_M)).all())
            and ((hole_sides >= 0.0) & (hole_sides <= MAX_OBJECT_SIZE_M)).all()):
        return _explained_scene(msg, ids, held)
    quaternions = np.ascontiguousarray(poses[:, 3:])
    for k, q in enumerate(quaternions):
        # The norm as np.linalg.norm of one quaternion has it (the same bits).
        norm = math.sqrt(q.dot(q))
        if norm == 0.0:
            quaternions[k] = (1.0, 0.0, 0.0, 0.0)
        else:
            quaternions[k] = q / norm
    # Scene copies every array (contiguous): no view of ``values`` is kept.
    return _scene(ids, poses[:-1, :3], quaternions[:-1], poses[-1, :3], quaternions[-1],
                  msg, held, sizes if sized else None, hole_sides)


def _pose_row(pose) -> tuple:
    p, q = pose.position, pose.orientation
    return p.x, p.y, p.z, q.w, q.x, q.y, q.z, 0.0, 0.0, 0.0, 0.0


def _object_row(obj) -> tuple:
    p, q, size = obj.pose.position, obj.pose.orientation, obj.size
    return p.x, p.y, p.z, q.w, q.x, q.y, q.z, size.x, size.y, size.z, obj.hole_side


def _scene(ids, positions, quaternions, ee_position, ee_quaternion, msg, held, sizes,
           hole_sides) -> Scene:
    try:
        scene = Scene(tuple(ids), positions, quaternions, ee_position, ee_quaternion,
                      bool(msg.gripper_closed), held, sizes, hole_sides)
        return scene.validate()
    except ValueError as err:
        raise SceneConversionError(str(err)) from err


def _check_ids(objects) -> list:
    """The ids of the objects; SceneConversionError naming the first bad one."""
    ids = []
    for i, obj in enumerate(objects):
        reason = check_name(obj.id, f'objects[{i}].id')
        if reason is None and not obj.id:
            reason = f'objects[{i}].id is empty'
        if reason is None and obj.id in ids:
            reason = f'objects[{i}].id {clip_text(obj.id)} is a duplicate'
        if reason is not None:
            raise SceneConversionError(reason)
        ids.append(obj.id)
    return ids


def _explained_scene(msg, ids, held) -> Scene:
    """`msg_to_scene`'s checks field by field, in message order: the error names the
    first bad field (and a scene that passes them is converted the same way)."""
    objects = msg.objects
    positions, quaternions = [], []
    for i, obj in enumerate(objects):
        p, q = pose_to_arrays(obj.pose)
        what = f'objects[{i}] ({clip_text(obj.id)}).pose'
        positions.append(_checked_position(p, f'{what}.position'))
        quaternions.append(_checked_quaternion(q, f'{what}.orientation'))
    ee_position, ee_quaternion = pose_to_arrays(msg.ee_pose)
    _checked_position(ee_position, 'ee_pose.position')
    ee_quaternion = _checked_quaternion(ee_quaternion, 'ee_pose.orientation')
    sizes = np.array([[o.size.x, o.size.y, o.size.z] for o in objects], dtype=np.float64)
    hole_sides = np.array([o.hole_side for o in objects], dtype=np.float64)
    # A message with unset sizes (all zero) means "task defaults"; keep the Scene default.
    sizes_arg = None
    if np.any(sizes != 0.0) or not np.all(np.isfinite(sizes)):
        for i, size in enumerate(sizes):
            for axis, value in zip('xyz', size):
                what = f'objects[{i}] ({clip_text(ids[i])}).size.{axis}'
                if not math.isfinite(value):
                    raise SceneConversionError(f'{what} contains NaN or inf: {value}')
                if not 0.0 < value <= MAX_OBJECT_SIZE_M:
                    raise SceneConversionError(
                        f'{what} must lie in (0, {MAX_OBJECT_SIZE_M:g}] m, got {value:g} '
                        '(give the sizes of all objects, or of none for the task sizes)')
        sizes_arg = sizes
    for i, side in enumerate(hole_sides):
        what = f'objects[{i}] ({clip_text(ids[i])}).hole_side'
        if not math.isfinite(side):
            raise SceneConversionError(f'{what} contains NaN or inf: {side}')
        reason = check_finite(float(side), what, 0.0, MAX_OBJECT_SIZE_M)
        if reason is not None:
            raise SceneConversionError(f'{reason} m')
    return _scene(ids, np.array(positions), np.array(quaternions), ee_position,
                  ee_quaternion, msg, held, sizes_arg, hole_sides)
