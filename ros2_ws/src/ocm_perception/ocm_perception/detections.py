"""Camera-frame detections + arm state -> the scene in the robot base frame (ROS-free).

The perception node's whole logic, without ROS, so that it is unit-tested on its own:

- :class:`Detections` (one ``ObjectDetections``: ids and poses in the camera frame) and
  :class:`ArmReading` (one ``ArmState``: TCP pose in the base frame, suction, vacuum seal)
  are plain values; the node converts messages into them.
- :class:`SceneTracker` maps the poses to the base frame with the calibration
  (``ocm_core.frames.transform_poses``), keeps the last pose seen of every object of the
  current episode, finds the held object (the object under the cup while the vacuum seals),
  adds the sensor noise (`SceneBuilder`, its own seeded generator), judges staleness, and
  says when a scene is due: :meth:`SceneTracker.poll` returns a :class:`Perception`
  (scene, seq, missing ids, stale flag, world id, episode, commands_done) or None.

Missing objects and stale data are reported, never hidden: a missing object keeps the
last pose published for it and is listed in ``missing_object_ids``; ``stale`` is set once
the newest detection is older than ``stale_after_s``. Times: ``*_stamp_s`` are sim time
(the message stamps), ``wall_s`` a monotonic wall clock that the caller passes in.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
import math

import numpy as np

from ocm_core.frames import matrix_pose, pose_matrix, transform_poses
from ocm_core.limits import clip_text, MAX_ABS_POSITION_M, MAX_OBJECTS, QUATERNION_NORM_RANGE
from ocm_core.scene import Scene
from ocm_core.transforms import quat_to_matrix_wxyz
from ocm_perception.scene_builder import SceneBuilder

#: Largest deviation of the calibration quaternion's norm from 1 that is accepted (and
#: normalised away); a bigger one is a typo, not rounding.
CALIBRATION_QUATERNION_TOL = 1e-3

#: Held-object test, in the TCP frame (z along the tool, down): the object's top face
#: within this of the cup tip (m), and the tip over the top face.
HELD_Z_TOL_M = 0.015


def check_calibration(values) -> tuple[np.ndarray, str | None]:
    """``camera_to_base`` (x, y, z, qw, qx, qy, qz) -> (base_from_camera 4x4, None), or
    (None, reason) when it is not 7 finite numbers with a unit quaternion (norm within
    CALIBRATION_QUATERNION_TOL of 1; it is normalised)."""
    values = list(values)
    if len(values) != 7:
        return None, (f'parameter camera_to_base must be 7 numbers (x y z qw qx qy qz), got '
                      f'{len(values)}: {clip_text(values)}')
    try:
        arr = np.array([float(v) for v in values])
    except (TypeError, ValueError):
        return None, f'parameter camera_to_base must be numbers, got {clip_text(values)}'
    if not np.all(np.isfinite(arr)):
        return None, f'parameter camera_to_base must be finite, got {arr.tolist()}'
    if np.any(np.abs(arr[:3]) > MAX_ABS_POSITION_M):
        return None, (f'parameter camera_to_base: position {arr[:3].tolist()} is more than '
                      f'{MAX_ABS_POSITION_M:g} m from the base')
    norm = float(np.linalg.norm(arr[3:]))
    if abs(norm - 1.0) > CALIBRATION_QUATERNION_TOL:
        return None, (f'parameter camera_to_base: quaternion {arr[3:].tolist()} (qw qx qy qz) '
                      f'has norm {norm:.6g}, expected a unit quaternion (within '
                      f'{CALIBRATION_QUATERNION_TOL:g})')
    return pose_matrix(arr[:3], arr[3:] / norm), None


def calibration_values(base_from_camera) -> tuple:
    """7 floats (x, y, z, qw, qx, qy, qz) of a 4x4 base_from_camera."""
    position, quaternion = matrix_pose(base_from_camera)
    return tuple(float(v) for v in (*position, *quaternion))


@dataclass(frozen=True)
class Detections:
    """One ObjectDetections message. positions (M, 3), quaternions (M, 4) wxyz, camera
    frame; stamp_s sim time (0: unknown)."""

    stamp_s: float
    world_id: str
    episode: int
    commands_done: int
    ids: tuple
    positions: np.ndarray
    quaternions: np.ndarray

    def key(self) -> tuple:
        """Content (everything but seq and stamp) for change detection."""
        return (self.world_id, self.episode, self.commands_done, self.ids,
                self.positions.tobytes(), self.quaternions.tobytes())


@dataclass(frozen=True)
class ArmReading:
    """One ArmState message: TCP pose in the base frame, suction and vacuum switch."""

    stamp_s: float
    world_id: str
    episode: int
    commands_done: int
    ee_position: np.ndarray
    ee_quaternion: np.ndarray
    suction_on: bool
    vacuum_seal: bool

    def key(self) -> tuple:
        # The counters too: a command that changed nothing visible (a hold, a suction
        # switch that sealed nothing) still gives a scene that says it is done.
        return (self.world_id, self.episode, self.commands_done, self.ee_position.tobytes(),
                self.ee_quaternion.tobytes(), self.suction_on, self.vacuum_seal)


@dataclass(frozen=True)
class Perception:
    """A scene to publish: base-frame `Scene` plus what SceneState carries besides it."""

    scene: Scene
    seq: int
    world_id: str
    episode: int
    stamp_s: float
    missing_object_ids: tuple
    stale: bool
    #: Arm commands the world had completed in both inputs (`scene_commands_done`).
    commands_done: int = 0


def scene_commands_done(detections: Detections, arm: ArmReading) -> int:
    """The ``commands_done`` a scene built from ``detections`` and ``arm`` reflects.

    The smaller of the two counters: the scene shows the world after command n only when
    both inputs do. Inputs of different worlds or episodes (the detections of a new
    episode with the arm state from before the reset) reflect no command: 0, "not
    counted", so that nobody who waits for a count takes that scene.
    """
    if (arm.world_id, int(arm.episode)) != (detections.world_id, int(detections.episode)):
        return 0
    return min(int(detections.commands_done), int(arm.commands_done))


def _valid_quaternion(q: np.ndarray) -> np.ndarray | None:
    norm = float(np.linalg.norm(q))
    low, high = QUATERNION_NORM_RANGE
    if not math.isfinite(norm) or not low <= norm <= high:
        return None
    return q / norm


def find_held(object_ids, positions, quaternions, sizes, ee_position, ee_quaternion):
    """Id of the object hanging under the cup, or None.

    An object counts when, in the TCP frame (z along the tool), its top face lies within
    HELD_Z_TOL_M of the tip and the tip lies over the top face; of several, the nearest.
    positions (N, 3), quaternions (N, 4), sizes (N, 3) full extents, base frame.
    """
    tcp_rot = quat_to_matrix_wxyz(ee_quaternion)
    local = (np.asarray(positions) - ee_position) @ tcp_rot      # rows: tcp_rot.T @ d
    best, best_err = None, math.inf
    for i, object_id in enumerate(object_ids):
        half = 0.5 * np.asarray(sizes[i])
        # The object's own up axis must oppose the tool axis (an upright object, tool down).
        up = quat_to_matrix_wxyz(quaternions[i])[:, 2]
        err_z = abs(local[i, 2] - half[2])
        if (float(up @ tcp_rot[:, 2]) > -0.5 or err_z > HELD_Z_TOL_M
                or math.hypot(local[i, 0], local[i, 1]) > max(half[0], half[1])):
            continue
        err = math.hypot(math.hypot(local[i, 0], local[i, 1]), err_z)
        if err < best_err:
            best, best_err = object_id, err
    return best


class SceneTracker:
    """Detections and arm readings of one task -> Perceptions (see the module docstring).

    Args:
        task: an ``ocm_core.task.Task``; its objects (task objects and distractors) are
            the scene's, in its order.
        base_from_camera: 4x4 calibration (the pose of the camera in the base frame).
        stale_after_s: data older than this (s) is stale.
        keepalive_s: republish the last scene (fresh seq) after this long (wall s).
        position_noise_std, yaw_noise_std, seed: sensor noise (`SceneBuilder`); each
            episode's noise is seeded from ``(seed, episode)``.
    """

    def __init__(self, task, base_from_camera, *, stale_after_s: float = 0.5,
                 keepalive_s: float = 1.0, position_noise_std: float = 0.0,
                 yaw_noise_std: float = 0.0, seed: int = 0) -> None:
        self.task = task
        self.base_from_camera = np.asarray(base_from_camera, dtype=np.float64)
        self.stale_after_s = float(stale_after_s)
        self.keepalive_s = float(keepalive_s)
        self.seed_value = int(seed)
        self.builder = SceneBuilder(task, position_noise_std=position_noise_std,
                                    yaw_noise_std=yaw_noise_std, seed=seed)
        self.seq = 0
        self._episode_key = None         # (world_id, episode) of the poses below
        self._seen = {}                  # id -> (position, quaternion), base frame, exact
        self._published_poses = {}       # id -> (position, quaternion) last published
        self._visible = ()               # ids in the newest detections
        self._held_id = None
        self._detections = None
        self._arm = None
        self._newest_stamp_s = 0.0       # newest sim time of any message of the world
        self._last_detection_wall_s = None
        self._last_message_wall_s = None
        self._data_key = None            # content of the last built scene
        self._last = None                # last Perception
        self._last_publish_wall_s = None
        self.problems = {}               # kind -> text: the current input problems

    # -- inputs ---------------------------------------------------------------------------
    def add_detections(self, detections: Detections, wall_s: float) -> None:
        """Take one detections message: map it to the base frame, remember the poses."""
        problems = []
        ids = tuple(str(i) for i in detections.ids)
        positions = np.asarray(detections.positions, dtype=np.float64).reshape(-1, 3)
        quaternions = np.asarray(detections.quaternions, dtype=np.float64).reshape(-1, 4)
        if len(ids) != len(positions) or len(ids) != len(quaternions):
            self._problem('malformed', f'ignored detections: {len(ids)} ids but '
                          f'{len(positions)} poses')
            return
        if len(ids) > MAX_OBJECTS:
            self._problem('malformed', f'ignored detections: {len(ids)} objects, the limit '
                          f'is {MAX_OBJECTS}')
            return
        self._problem('malformed', None)
        key = (detections.world_id, int(detections.episode))
        if key != self._episode_key:
            # A new episode (or world): the poses seen before belong to another placement.
            self._episode_key = key
            self._seen.clear()
            self._published_poses.clear()
            self._held_id = None
            self._newest_stamp_s = 0.0
            self.builder.seed(np.random.SeedSequence([self.seed_value, int(key[1])]))
        known = set(self.task.object_ids)
        unknown, invalid, visible = [], [], []
        keep = []
        for k, object_id in enumerate(ids):
            if object_id not in known:
                unknown.append(object_id)
                continue
            if object_id in visible:
                problems.append(f'duplicate detection of {clip_text(object_id)}')
                continue
            q = _valid_quaternion(quaternions[k])
            if (q is None or not np.all(np.isfinite(positions[k]))
                    or np.any(np.abs(positions[k]) > MAX_ABS_POSITION_M)):
                invalid.append(object_id)
                continue
            visible.append(object_id)
            keep.append((k, q))
        if keep:
            rows = [k for k, _ in keep]
            base_p, base_q = transform_poses(self.base_from_camera, positions[rows],
                                             np.array([q for _, q in keep]))
            for object_id, p, q in zip(visible, base_p, base_q):
                self._seen[object_id] = (p, q)
        if unknown:
            problems.append(f'detections of objects not in task {clip_text(self.task.name)} '
                            f'ignored: {clip_text(sorted(set(unknown)), 200)}')
        if invalid:
            problems.append(f'detections with a NaN, far-off or non-unit pose ignored: '
                            f'{clip_text(invalid, 200)}')
        self._problem('content', '; '.join(problems) or None)
        self._visible = tuple(visible)
        self._detections = detections
        self._newest_stamp_s = max(self._newest_stamp_s, float(detections.stamp_s))
        self._last_detection_wall_s = self._last_message_wall_s = wall_s

    def add_arm(self, arm: ArmReading, wall_s: float) -> None:
        """Take one arm state (TCP pose in the base frame)."""
        values = np.concatenate([arm.ee_position, arm.ee_quaternion])
        q = _valid_quaternion(np.asarray(arm.ee_quaternion, dtype=np.float64))
        if (not np.all(np.isfinite(values)) or q is None
                or np.any(np.abs(arm.ee_position) > MAX_ABS_POSITION_M)):
            self._problem('arm', f'ignored an arm state with a NaN, far-off or non-unit TCP '
                          f'pose: {clip_text(values.tolist(), 200)}')
            return
        self._problem('arm', None)
        self._arm = replace(arm, ee_position=np.asarray(arm.ee_position, dtype=np.float64),
                            ee_quaternion=q)
        if self._episode_key is not None and arm.world_id == self._episode_key[0]:
            self._newest_stamp_s = max(self._newest_stamp_s, float(arm.stamp_s))
        self._last_message_wall_s = wall_s

    def _problem(self, kind: str, text: str | None) -> None:
        if text is None:
            self.problems.pop(kind, None)
        else:
            self.problems[kind] = text

    # -- state ----------------------------------------------------------------------------
    def missing(self) -> tuple:
        """Objects of the task not in the newest detections, in task order."""
        return tuple(i for i in self.task.object_ids if i not in self._visible)

    def unseen(self) -> tuple:
        """Objects never seen in this episode: no pose to report yet."""
        return tuple(i for i in self.task.object_ids if i not in self._seen)

    def is_stale(self, wall_s: float) -> bool:
        """The newest detection is older than stale_after_s: in sim time (the newest stamp
        of any message of this world minus the detection's), and in wall time when no
        message came at all for that long (or the stamps carry no time)."""
        if self._detections is None:
            return True
        limit = self.stale_after_s
        if wall_s - self._last_message_wall_s > limit:
            return True
        stamp = float(self._detections.stamp_s)
        if stamp > 0.0:
            return self._newest_stamp_s - stamp > limit
        return wall_s - self._last_detection_wall_s > limit

    def waiting_for(self) -> str | None:
        """Why no scene can be built yet, or None."""
        if self._detections is None:
            return 'no detections yet'
        if self._arm is None:
            return 'no arm state yet'
        if self._arm.world_id != self._detections.world_id:
            return (f'arm state of world {clip_text(self._arm.world_id)}, detections of '
                    f'{clip_text(self._detections.world_id)}')
        unseen = self.unseen()
        if unseen:
            return f'objects never detected in this episode: {list(unseen)}'
        return None

    # -- output ---------------------------------------------------------------------------
    def poll(self, wall_s: float) -> Perception | None:
        """The scene to publish now, or None: a new one when the inputs changed, the last
        one again (fresh seq) when its stale flag changed or the keep-alive is due."""
        if self.waiting_for() is not None:
            return None
        stale = self.is_stale(wall_s)
        data_key = (self._detections.key(), self._arm.key())
        if data_key != self._data_key:
            self._data_key = data_key
            return self._emit(self._build(stale), wall_s)
        if stale != self._last.stale or wall_s - self._last_publish_wall_s >= self.keepalive_s:
            return self._emit(replace(self._last, stale=stale), wall_s)
        return None

    def _emit(self, perception: Perception, wall_s: float) -> Perception:
        self.seq += 1
        self._last = replace(perception, seq=self.seq)
        self._last_publish_wall_s = wall_s
        return self._last

    def _build(self, stale: bool) -> Perception:
        ids = self.task.object_ids
        missing = self.missing()
        arm, det = self._arm, self._detections
        positions = np.array([self._seen[i][0] for i in ids])
        quaternions = np.array([self._seen[i][1] for i in ids])
        held = None
        if arm.suction_on and arm.vacuum_seal:
            held = find_held(ids, positions, quaternions, self.task.sizes, arm.ee_position,
                             arm.ee_quaternion)
            if held is None and self._held_id in missing:
                # An unbroken seal holds the same object, even when the camera lost it.
                held = self._held_id
        self._held_id = held
        scene = self.builder.build(self._seen, (arm.ee_position, arm.ee_quaternion),
                                   arm.suction_on, held)
        for object_id in missing:
            # Not seen now: report the last pose published for it, without new noise.
            if object_id in self._published_poses:
                k = ids.index(object_id)
                scene.positions[k], scene.quaternions[k] = self._published_poses[object_id]
        for k, object_id in enumerate(ids):
            self._published_poses[object_id] = (scene.positions[k].copy(),
                                                scene.quaternions[k].copy())
        return Perception(scene=scene, seq=0, world_id=det.world_id, episode=det.episode,
                          stamp_s=float(det.stamp_s), missing_object_ids=missing, stale=stale,
                          commands_done=scene_commands_done(det, arm))

    def status(self, wall_s: float) -> dict:
        """What the node logs when it changes: waiting reason, missing, stale, problems."""
        waiting = self.waiting_for()
        return {'waiting': waiting,
                'missing': None if waiting else self.missing(),
                'stale': None if waiting else self.is_stale(wall_s),
                **{f'problem.{k}': v for k, v in sorted(self.problems.items())}}
