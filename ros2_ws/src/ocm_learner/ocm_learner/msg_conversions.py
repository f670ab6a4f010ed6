"""Conversions between the core `Scene` (numpy, wxyz) and `ocm_interfaces` messages.

Message types are imported lazily so the module imports without a built workspace; it
needs no rclpy. geometry_msgs quaternions have named fields, so the (w, x, y, z) order of
the cores is kept explicit here, at the boundary.
"""
from __future__ import annotations

import math

import numpy as np

from ocm_learner.scene import Scene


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
                 stamp=None, episode: int = 0, world_id: str = ''):
    """Scene -> ocm_interfaces/SceneState. ``shapes``/``colors`` map object id -> name;
    ``episode`` is the world's reset counter, ``world_id`` the publishing world's id."""
    from ocm_interfaces.msg import ObjectState, SceneState

    msg = SceneState()
    msg.episode = int(episode)
    msg.world_id = str(world_id)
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


def msg_to_scene(msg) -> Scene:
    """ocm_interfaces/SceneState -> a validated Scene; SceneConversionError when invalid."""
    ids = [o.id for o in msg.objects]
    if not ids:
        raise SceneConversionError('scene has no objects')
    poses = [pose_to_arrays(o.pose) for o in msg.objects]
    sizes = [[o.size.x, o.size.y, o.size.z] for o in msg.objects]
    # A message with unset sizes (all zero) means "task defaults"; keep the Scene default.
    sizes_arg = None if all(not any(s) for s in sizes) else sizes
    held = None
    if msg.held_object_id:
        if msg.held_object_id not in ids:
            raise SceneConversionError(
                f"held_object_id '{msg.held_object_id}' is not one of the objects {ids}")
        held = ids.index(msg.held_object_id)
    ee_position, ee_quaternion = pose_to_arrays(msg.ee_pose)
    if not np.any(ee_quaternion):
        ee_quaternion = np.array([1.0, 0.0, 0.0, 0.0])
    quaternions = np.array([q for _, q in poses])
    # An all-zero quaternion is the message default: read it as identity.
    quaternions[~quaternions.any(axis=1)] = (1.0, 0.0, 0.0, 0.0)
    values = [v for p, q in poses for v in (*p, *q)] + list(ee_position)
    if not all(math.isfinite(v) for v in values):
        raise SceneConversionError('scene contains NaN or inf values')
    try:
        scene = Scene(tuple(ids), np.array([p for p, _ in poses]), quaternions, ee_position,
                      ee_quaternion, bool(msg.gripper_closed), held, sizes_arg,
                      [o.hole_side for o in msg.objects])
        return scene.validate()
    except ValueError as err:
        raise SceneConversionError(str(err)) from err
