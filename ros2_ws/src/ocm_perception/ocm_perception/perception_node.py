"""Perception node: camera-frame detections -> the scene in the robot base frame.

Topics (names relative to the node's namespace):
- subscribes ``ocm/camera/detections`` (ocm_interfaces/ObjectDetections, sensor QoS):
  object ids and poses in the camera's optical frame, as the Kinect2 stand-in reports them;
- subscribes ``ocm/arm/state`` (ocm_interfaces/ArmState, sensor QoS): TCP pose in the base
  frame, suction and vacuum switch;
- publishes ``ocm/perception/scene`` (ocm_interfaces/SceneState, latched): the scene in
  ``base_link``, with a ``seq`` that counts up per published scene, the ``world_id`` and
  ``episode`` of the detections, the stamp of the detections it was built from,
  ``missing_object_ids``, ``stale`` and ``commands_done`` (the arm commands both the
  detections and the arm state had seen completed; 0 while they are of different
  episodes: `ocm_perception.detections.scene_commands_done`).

A new scene goes out when a detection or an arm state arrives whose content changed, the
last one again (new seq) when it turns stale or fresh, and at least every
``keepalive_period_s``. Missing objects keep their last pose and are listed; data older
than ``stale_after_s`` is flagged. Both, and ignored inputs, are logged once per change.
The logic is `ocm_perception.detections.SceneTracker`; this node only moves messages.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import time

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ocm_core.fields import doc_field
from ocm_core.frames import BASE_FRAME, CAMERA_FRAME, kinect_in_base
from ocm_core.limits import (
    clip_message,
    clip_text,
    MAX_POSE_NOISE_STD_M,
    MAX_SEED,
)
from ocm_core.task import load_task
from ocm_interfaces.msg import ArmState, ObjectDetections, SceneState
from ocm_perception.detections import (
    ArmReading,
    calibration_values,
    check_calibration,
    Detections,
    SceneTracker,
)
from ocm_ros.msg_conversions import pose_to_arrays, scene_to_msg
from ocm_ros.node_config import declare_config
from ocm_ros.node_runtime import run_spinning_node
from ocm_ros.qos import LATCHED_STATE_QOS, SENSOR_DATA_QOS

#: Period (wall s) of the check for staleness and keep-alive.
POLL_PERIOD_S = 0.05


@dataclass
class PerceptionNodeConfig:
    """Parameters of the perception node (stale_after_s and keepalive_period_s may change
    at run time; the rest is read at start)."""

    task: str = doc_field('b', 'Task whose objects make the scene (a..d or a task file).',
                          read_only=True)
    camera_to_base: tuple = doc_field(
        calibration_values(kinect_in_base()),
        'Calibration: pose of the camera optical frame in base_link, x y z (m) qw qx qy qz '
        '(a unit quaternion). Default: the simulated overhead Kinect2.', read_only=True)
    stale_after_s: float = doc_field(
        0.5, 'Detections older than this (s; sim time from the stamps, wall time when no '
        'message comes) are reported stale.', low=0.001, high=3600.0)
    keepalive_period_s: float = doc_field(
        1.0, 'Republish the last scene (new seq) at least this often (s).', low=0.05,
        high=3600.0)
    position_noise_std: float = doc_field(
        0.0, 'Std (m) of Gaussian noise on perceived object positions.', low=0.0,
        high=MAX_POSE_NOISE_STD_M, read_only=True)
    yaw_noise_std: float = doc_field(0.0, 'Std (rad) of Gaussian noise on perceived yaw.',
                                     low=0.0, high=1.0, read_only=True)
    seed: int = doc_field(0, 'Seed of the pose noise (with the episode number).', low=0,
                          high=MAX_SEED, read_only=True)


def _stamp_s(stamp) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


#: Largest stamp a builtin_interfaces/Time holds (sec is an int32).
MAX_STAMP_S = float(2**31 - 1)


def _stamp_msg(seconds: float):
    """builtin_interfaces/Time of ``seconds``, clamped to [0, MAX_STAMP_S].

    The input stamps are anybody's: sec is an int32 (negative ones exist) and nanosec may
    exceed 1e9. rclpy's Time refused negative nanoseconds with a ValueError that escaped
    the callback and ended the node (issue 10, test_fuzz_graph); a sec beyond the int32
    range wrapped to a negative stamp when the scene was serialised.
    """
    from builtin_interfaces.msg import Time as TimeMsg

    if not math.isfinite(seconds):
        seconds = 0.0
    nanoseconds = int(round(min(max(seconds, 0.0), MAX_STAMP_S) * 1e9))
    return TimeMsg(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


class PerceptionNode(Node):
    """Publishes the SceneState that a SceneTracker builds from detections and arm state."""

    def __init__(self) -> None:
        super().__init__('perception_node')
        self.config = declare_config(self, PerceptionNodeConfig)
        base_from_camera, reason = check_calibration(self.config.camera_to_base)
        if reason is not None:
            raise ValueError(reason)
        self._task = load_task(self.config.task)
        self._shapes = {o.id: o.shape for o in self._task.all_objects}
        self._colors = {o.id: o.color for o in self._task.all_objects}
        self._tracker = SceneTracker(
            self._task, base_from_camera, stale_after_s=self.config.stale_after_s,
            keepalive_s=self.config.keepalive_period_s,
            position_noise_std=self.config.position_noise_std,
            yaw_noise_std=self.config.yaw_noise_std, seed=self.config.seed)
        self._status = {}
        self._frame_problem = None
        self._publisher = self.create_publisher(SceneState, 'ocm/perception/scene',
                                                LATCHED_STATE_QOS)
        self.create_subscription(ObjectDetections, 'ocm/camera/detections',
                                 self._on_detections, SENSOR_DATA_QOS)
        self.create_subscription(ArmState, 'ocm/arm/state', self._on_arm, SENSOR_DATA_QOS)
        # Wall clock, whatever use_sim_time says: staleness must show when /clock stops too.
        self.create_timer(POLL_PERIOD_S, self._poll, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f'perception node ready: task {self._task.name}, camera_to_base '
            f'{[round(v, 6) for v in self.config.camera_to_base]}, stale after '
            f'{self.config.stale_after_s:g} s, noise {self.config.position_noise_std:g} m / '
            f'{self.config.yaw_noise_std:g} rad')

    def _on_detections(self, msg: ObjectDetections) -> None:
        if msg.header.frame_id and msg.header.frame_id != CAMERA_FRAME:
            self._frame_problem = (f'detections in frame {clip_text(msg.header.frame_id)} '
                                   f'ignored; expected {CAMERA_FRAME}')
            self._poll()
            return
        self._frame_problem = None
        poses = [pose_to_arrays(p) for p in msg.poses]
        detections = Detections(
            stamp_s=_stamp_s(msg.header.stamp), world_id=msg.world_id,
            episode=int(msg.episode), commands_done=int(msg.commands_done),
            ids=tuple(msg.ids), positions=np.array([p for p, _ in poses]).reshape(-1, 3),
            quaternions=np.array([q for _, q in poses]).reshape(-1, 4))
        self._tracker.add_detections(detections, time.monotonic())
        self._poll()

    def _on_arm(self, msg: ArmState) -> None:
        position, quaternion = pose_to_arrays(msg.ee_pose)
        self._tracker.add_arm(ArmReading(
            stamp_s=_stamp_s(msg.header.stamp), world_id=msg.world_id,
            episode=int(msg.episode), commands_done=int(msg.commands_done),
            ee_position=position, ee_quaternion=quaternion, suction_on=bool(msg.suction_on),
            vacuum_seal=bool(msg.vacuum_seal)), time.monotonic())
        # At once, not at the next poll: a client waiting for the scene after its command
        # (commands_done) needs the arm state of that command as much as the detections.
        self._poll()

    def _poll(self) -> None:
        # Run-time parameter changes (declare_config keeps self.config current).
        self._tracker.stale_after_s = self.config.stale_after_s
        self._tracker.keepalive_s = self.config.keepalive_period_s
        now = time.monotonic()
        perception = self._tracker.poll(now)
        status = self._tracker.status(now)
        if self._frame_problem is not None:
            status['problem.frame'] = self._frame_problem
        self._report(status)
        if perception is None:
            return
        stamp = _stamp_msg(perception.stamp_s)
        msg = scene_to_msg(perception.scene, self._shapes, self._colors, BASE_FRAME, stamp,
                           perception.episode, perception.world_id,
                           commands_done=perception.commands_done)
        msg.seq = perception.seq
        msg.missing_object_ids = list(perception.missing_object_ids)
        msg.stale = perception.stale
        self._publisher.publish(msg)

    def _report(self, status: dict) -> None:
        """Log each entry of ``status`` that changed since the last report (not per msg)."""
        log = self.get_logger()
        for key in sorted(set(status) | set(self._status)):
            value = status.get(key)
            if self._status.get(key) == value:
                continue
            self._status[key] = value
            if key.startswith('problem.'):
                if value is not None:
                    log.warning(clip_message(value))
                else:
                    log.info(f'inputs fine again ({key[len("problem."):]})')
            elif value is None:
                continue
            elif key == 'waiting':
                log.warning(f'no scene yet: {clip_message(value)}')
            elif key == 'missing':
                if value:
                    log.warning(f'objects missing from the detections (last pose kept): '
                                f'{list(value)}')
                else:
                    log.info('every object detected')
            elif key == 'stale':
                if value:
                    log.warning(f'detections stale: none for more than '
                                f'{self.config.stale_after_s:g} s')
                else:
                    log.info('detections fresh again')


def main(args=None) -> None:
    """Run the node until Ctrl-C (SIGINT) or SIGTERM: exit code 0; 2 for bad parameters
    (`ocm_ros.node_runtime.run_spinning_node`)."""
    run_spinning_node(PerceptionNode, 'perception_node', args)


if __name__ == '__main__':
    main()
