"""The suction gripper of the cell: vacuum state, the hold constraint and the seal check.

The cup attaches an object only when its lip presses on the object's top face (contacts
plus geometry, `SuctionParams`); the object is then held where it is relative to the cup
by a force-limited fixed constraint, and the seal breaks when the object is pulled too
far off the cup. It acts on a `World`'s PyBullet client; `World.step_simulation` calls
`update` every physics step.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import TYPE_CHECKING

import numpy as np
import pybullet as pb

from ocm_core.transforms import quat_to_matrix_wxyz

if TYPE_CHECKING:
    from ocm_sim.world import World


@dataclass
class SuctionParams:
    """Pneumatic suction cup: what it can hold and when the seal holds."""

    max_force: float = 40.0  # N, ~ a 30 mm cup at -0.6 bar; limits the hold constraint
    attach_height_tol: float = 0.006  # cup lip within this of the top face plane (m)
    attach_tilt_tol: float = math.radians(20.0)  # top face normal vs. tool axis
    face_margin: float = 0.004  # lip centre this far inside the solid top face (m)
    seal_break_distance: float = 0.008  # object pulled this far off the cup: seal lost (m)
    seal_break_angle: float = math.radians(15.0)


class SuctionGripper:
    """Vacuum state, the hold constraint and the seal check of the suction cup."""

    def __init__(self, world: World, params: SuctionParams):
        self.world = world
        self.params = params
        self.vacuum = False
        self.held_body: int | None = None
        self.constraint: int | None = None
        self.dropped = False  # latched when the seal breaks with an object on the cup
        self._rel_pos = np.zeros(3)
        self._rel_rot = np.eye(3)

    def reset(self) -> None:
        """Vacuum off, nothing held (the constraint must already be gone)."""
        self.vacuum = False
        self.held_body = None
        self.constraint = None
        self.dropped = False

    def set_vacuum(self, on: bool) -> None:
        """Switch the vacuum; switching it on tries to attach at once, off releases."""
        self.vacuum = bool(on)
        if self.vacuum:
            self.dropped = False
            self.try_attach()
        else:
            self.release()

    def release(self) -> None:
        """Remove the hold constraint; physics takes the object from here."""
        w = self.world
        if self.constraint is not None:
            pb.removeConstraint(self.constraint, physicsClientId=w.client)
        if self.held_body is not None:
            pb.setCollisionFilterPair(w.robot, self.held_body, w.cup_link, -1, 1,
                                      physicsClientId=w.client)
        self.constraint = None
        self.held_body = None

    def _tcp_frame(self):
        pos, quat = self.world.tcp_pose()
        return pos, quat_to_matrix_wxyz(quat)

    def try_attach(self) -> bool:
        """Attach the object whose top face the cup lip touches (contacts + geometry)."""
        w = self.world
        if self.held_body is not None or not self.vacuum:
            return self.held_body is not None
        contacts = pb.getContactPoints(bodyA=w.robot, linkIndexA=w.cup_link,
                                       physicsClientId=w.client)
        touched = sorted({c[2] for c in contacts if c[2] in w.body_to_id})
        tcp_pos, tcp_rot = self._tcp_frame()
        tool_axis = tcp_rot[:, 2]
        for body in touched:
            geom = w.geometries[w.body_to_id[body]]
            pos, quat = w.body_pose(body)
            rot = quat_to_matrix_wxyz(quat)
            up = rot[:, 2]
            # The top face normal must oppose the tool axis (cup pressed onto the face).
            if float(np.dot(up, -tool_axis)) < math.cos(self.params.attach_tilt_tol):
                continue
            local = rot.T @ (tcp_pos - pos)
            if abs(local[2] - geom.half_height) > self.params.attach_height_tol:
                continue
            if not geom.top_face_contains(local[:2], margin=self.params.face_margin):
                continue
            self._attach(body, tcp_pos, tcp_rot, pos, rot)
            return True
        return False

    def _attach(self, body, tcp_pos, tcp_rot, obj_pos, obj_rot) -> None:
        w = self.world
        # Hold the object where it is relative to the cup (no snapping).
        rel_pos = tcp_rot.T @ (obj_pos - tcp_pos)
        rel_rot = tcp_rot.T @ obj_rot
        rel_q = _matrix_to_xyzw(rel_rot)
        self.constraint = pb.createConstraint(
            w.robot, w.tcp_link, body, -1, pb.JOINT_FIXED, [0, 0, 0],
            parentFramePosition=rel_pos.tolist(), childFramePosition=[0, 0, 0],
            parentFrameOrientation=rel_q, childFrameOrientation=[0, 0, 0, 1],
            physicsClientId=w.client)
        pb.changeConstraint(self.constraint, maxForce=self.params.max_force,
                            physicsClientId=w.client)
        # The cup and the held object must not fight the constraint through contacts.
        pb.setCollisionFilterPair(w.robot, body, w.cup_link, -1, 0, physicsClientId=w.client)
        self.held_body = body
        self._rel_pos = rel_pos
        self._rel_rot = rel_rot

    def update(self) -> None:
        """Per physics step: grab what touches an active cup; break a stretched seal."""
        if not self.vacuum:
            return
        if self.held_body is None:
            self.try_attach()
            return
        tcp_pos, tcp_rot = self._tcp_frame()
        pos, quat = self.world.body_pose(self.held_body)
        rel_pos = tcp_rot.T @ (pos - tcp_pos)
        rel_rot = tcp_rot.T @ quat_to_matrix_wxyz(quat)
        err_pos = float(np.linalg.norm(rel_pos - self._rel_pos))
        cos_a = (np.trace(self._rel_rot.T @ rel_rot) - 1.0) / 2.0
        err_ang = float(np.arccos(np.clip(cos_a, -1.0, 1.0)))
        if err_pos > self.params.seal_break_distance or err_ang > self.params.seal_break_angle:
            self.release()
            self.dropped = True

    @property
    def held_object_id(self) -> str | None:
        """Id of the held object, or None."""
        return None if self.held_body is None else self.world.body_to_id[self.held_body]


def _matrix_to_xyzw(m: np.ndarray) -> list[float]:
    """Rotation matrix -> quaternion (x, y, z, w)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    return (q / np.linalg.norm(q)).tolist()
