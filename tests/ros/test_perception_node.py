"""The perception node's contract: a real perception_node process on an isolated domain.

The test's own node stands in for the sim node: it publishes ObjectDetections (camera
frame) and ArmState (base frame) with sensor QoS, and reads the latched SceneState on
``/ocm/perception/scene``.
"""
from __future__ import annotations

import subprocess
import sys
import threading

import numpy as np
import pytest

from ocm_core.frames import invert, pose_matrix, transform_poses

pytestmark = pytest.mark.ros

WORLD = 'test-world'
#: A calibration that is not the default: camera 0.9 m up, tilted and turned.
CAMERA_POSITION = (0.5, -0.1, 0.9)
CAMERA_QUATERNION = tuple((np.array([0.1, 0.9, -0.4, 0.15])
                           / np.linalg.norm([0.1, 0.9, -0.4, 0.15])).tolist())
CAMERA_TO_BASE = CAMERA_POSITION + CAMERA_QUATERNION
STALE_AFTER_S = 0.5


def _param(values) -> str:
    return 'camera_to_base:=[' + ','.join(repr(float(v)) for v in values) + ']'


def _stamp(seconds: float):
    from builtin_interfaces.msg import Time

    sec = int(seconds)
    return Time(sec=sec, nanosec=int(round((seconds - sec) * 1e9)))


class FakeSim:
    """Publishes detections of a base-frame scene and the arm state, like the sim node."""

    def __init__(self, session, task, scene, base_from_camera, rate_hz=20.0):
        from ocm_interfaces.msg import ArmState, ObjectDetections
        from ocm_ros.qos import SENSOR_DATA_QOS

        self.task, self.scene = task, scene
        self.camera_from_base = invert(base_from_camera)
        self.visible = list(task.object_ids)
        self.episode = 0
        self.commands_done = 0
        self.arm_episode = None  # None: the detections' (a lagging arm state otherwise)
        self.arm_commands_done = None
        self.det_pub = session.node.create_publisher(ObjectDetections,
                                                     '/ocm/camera/detections', SENSOR_DATA_QOS)
        self.arm_pub = session.node.create_publisher(ArmState, '/ocm/arm/state',
                                                     SENSOR_DATA_QOS)
        self.period = 1.0 / rate_hz
        self.sim_time = 100.0
        self.seq = 0
        self.lock = threading.Lock()
        self.running = threading.Event()
        self.running.set()
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _loop(self):
        while not self.stopping.wait(self.period):
            if self.running.is_set():
                with self.lock:
                    self.publish()

    def publish(self):
        from ocm_core.frames import BASE_FRAME, CAMERA_FRAME
        from ocm_interfaces.msg import ArmState, ObjectDetections
        from ocm_ros.msg_conversions import arrays_to_pose

        self.sim_time += self.period
        self.seq += 1
        rows = [self.task.object_ids.index(i) for i in self.visible]
        positions, quaternions = transform_poses(self.camera_from_base,
                                                 self.scene.positions[rows],
                                                 self.scene.quaternions[rows])
        det = ObjectDetections()
        det.header.stamp, det.header.frame_id = _stamp(self.sim_time), CAMERA_FRAME
        det.seq, det.world_id, det.episode = self.seq, WORLD, self.episode
        det.commands_done = self.commands_done
        det.ids = list(self.visible)
        det.poses = [arrays_to_pose(p, q) for p, q in zip(positions, quaternions)]
        arm = ArmState()
        arm.header.stamp, arm.header.frame_id = _stamp(self.sim_time), BASE_FRAME
        arm.seq, arm.world_id = self.seq, WORLD
        arm.episode = self.episode if self.arm_episode is None else self.arm_episode
        arm.commands_done = (self.commands_done if self.arm_commands_done is None
                             else self.arm_commands_done)
        arm.ee_pose = arrays_to_pose(self.scene.ee_position, self.scene.ee_quaternion)
        self.det_pub.publish(det)
        self.arm_pub.publish(arm)

    def close(self):
        self.stopping.set()
        self.thread.join(5.0)


class Scenes:
    """The SceneStates received on /ocm/perception/scene (latched QoS)."""

    def __init__(self, session):
        from ocm_interfaces.msg import SceneState
        from ocm_ros.qos import LATCHED_STATE_QOS

        self.session = session
        self.received = []
        session.node.create_subscription(SceneState, '/ocm/perception/scene',
                                         self.received.append, LATCHED_STATE_QOS,
                                         callback_group=session.callback_group)

    def wait(self, predicate, timeout_s=20.0, what='a scene'):
        found = []

        def check():
            for msg in list(self.received):
                if predicate(msg):
                    found.append(msg)
                    return True
            return False

        assert self.session.wait_for(check, timeout_s), (
            f'no {what} within {timeout_s} s; last: '
            f'{self.received[-1] if self.received else None}')
        return found[0]


def _poses(msg):
    from ocm_ros.msg_conversions import pose_to_arrays

    pairs = [pose_to_arrays(o.pose) for o in msg.objects]
    return np.array([p for p, _ in pairs]), np.array([q for _, q in pairs])


def _same_rotations(a, b, tol):
    return all(min(np.abs(x - y).max(), np.abs(x + y).max()) < tol for x, y in zip(a, b))


@pytest.fixture
def graph(launch, ros_session):
    from ocm_core.task import load_task

    task = load_task('b')
    scene = task.sample_initial_scene(np.random.default_rng(2))
    base_from_camera = pose_matrix(CAMERA_POSITION, CAMERA_QUATERNION)
    proc = launch('ocm_perception', 'perception_node', '--ros-args', '-p', 'task:=b',
                  '-p', _param(CAMERA_TO_BASE), '-p', f'stale_after_s:={STALE_AFTER_S}',
                  '-p', 'keepalive_period_s:=0.3')
    scenes = Scenes(ros_session)
    sim = FakeSim(ros_session, task, scene, base_from_camera)
    try:
        yield task, scene, sim, scenes, proc
    finally:
        sim.close()


def test_the_scene_is_latched_in_base_link_with_seq_and_episode(graph, ros_session):
    task, scene, sim, scenes, proc = graph
    first = scenes.wait(lambda m: True, 60.0)
    assert first.header.frame_id == 'base_link'
    assert (first.world_id, first.episode, first.stale) == (WORLD, 0, False)
    assert list(first.missing_object_ids) == []
    assert [o.id for o in first.objects] == list(task.object_ids)
    positions, quaternions = _poses(first)
    np.testing.assert_allclose(positions, scene.positions, atol=1e-6)
    assert _same_rotations(quaternions, scene.quaternions, 1e-6)
    np.testing.assert_allclose([[o.size.x, o.size.y, o.size.z] for o in first.objects],
                               task.sizes)
    # Keep-alive: the same content comes again with a fresh seq, counting up (by one per
    # scene: the pure tests; a latched depth-1 topic may skip one here).
    scenes.wait(lambda m: m.seq >= first.seq + 3, 10.0, 'keep-alive scenes')
    seqs = [m.seq for m in scenes.received]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    np.testing.assert_allclose(_poses(scenes.received[-1])[0], positions, atol=1e-12)
    # A late subscriber gets the latest scene at once (latched).
    late = Scenes(ros_session)
    got = late.wait(lambda m: True, 10.0, 'the latched scene')
    assert got.seq >= first.seq
    # The episode of the detections is the scene's.
    with sim.lock:
        sim.episode = 4
    scenes.wait(lambda m: m.episode == 4 and m.world_id == WORLD, 10.0, 'episode 4')
    assert proc.alive()


def test_missing_objects_are_listed_with_their_last_pose_and_stale_data_flagged(graph):
    task, scene, sim, scenes, proc = graph
    scenes.wait(lambda m: True, 60.0)
    lost = task.object_ids[0]
    with sim.lock:
        sim.visible = list(task.object_ids[1:])
        sim.scene = scene.copy()
        sim.scene.positions[1:, 0] += 0.02
    msg = scenes.wait(lambda m: list(m.missing_object_ids) == [lost] and not m.stale, 10.0,
                      'a missing object')
    positions, _ = _poses(msg)
    np.testing.assert_allclose(positions[0], scene.positions[0], atol=1e-6)
    np.testing.assert_allclose(positions[1:], sim.scene.positions[1:], atol=1e-6)
    assert not msg.stale
    # The camera goes silent: stale after the limit, the last poses kept.
    sim.running.clear()
    # A scene of the silent period: a stall of the fake camera's thread earlier in the
    # test (seen on CI) makes an early stale scene, which is not the one looked for.
    silent_from = scenes.received[-1].seq
    stale = scenes.wait(lambda m: m.stale and m.seq >= silent_from, 10.0, 'a stale scene')
    np.testing.assert_allclose(_poses(stale)[0], positions, atol=1e-12)
    assert list(stale.missing_object_ids) == [lost]
    # Stay silent for two more keep-alive scenes: a node that warned per scene would warn
    # three times in this one stale period.
    scenes.wait(lambda m: m.stale and m.seq >= stale.seq + 2, 10.0, 'more stale scenes')
    # Fresh data clears it, and the object is back.
    with sim.lock:
        sim.visible = list(task.object_ids)
    sim.running.set()
    fresh = scenes.wait(lambda m: m.seq > stale.seq and not m.stale
                        and not m.missing_object_ids, 10.0, 'a fresh scene')
    np.testing.assert_allclose(_poses(fresh)[0], sim.scene.positions, atol=1e-6)
    out = proc.output()
    assert out.count('objects missing from the detections') == 1, out
    # One warning per stale period. Count up to the end of the silent period only: on a
    # loaded machine the fake camera's thread can stall past 0.5 s again afterwards, and
    # that later, real stale period is warned about too (CI on b7171fe).
    silent_period = out.index('detections stale')
    silent_period = out[:out.index('detections fresh again', silent_period)]
    assert silent_period.count('detections stale') == 1, out


@pytest.mark.parametrize('param,phrase', [
    (_param((0.0, 0.0, 1.0, 0.9, 0.0, 0.0, 0.0)), 'has norm 0.9, expected a unit quaternion'),
    (_param((0.0, 0.0, 1.0, 1.0, 0.0, 0.0)), 'camera_to_base must be 7 numbers'),
    ('camera_to_base:=[0.0,0.0,1.0,.nan,0.0,0.0,0.0]', 'must be finite'),
    ('stale_after_s:=0.0', 'stale_after_s'),
    ('position_noise_std:=-0.1', 'position_noise_std'),
    ('task:=no_such_task', 'no_such_task'),
])
def test_bad_start_parameters_exit_with_code_2_and_say_why(ros_env, param, phrase):
    run = subprocess.run([sys.executable, '-m', 'ocm_bringup.cli', 'run', 'ocm_perception',
                          'perception_node', '--ros-args', '-p', param],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 2, run.stdout + run.stderr
    assert phrase in run.stderr, run.stderr
    assert 'Traceback' not in run.stderr


def test_sim_node_to_perception_node_gives_the_reset_scene(launch, ros_session):
    """The real chain: sim_node's detections through perception_node (default calibration:
    the simulated Kinect2) give the sim's own ground-truth reset scene."""
    from harness.processes import wait_for_service
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.msg_conversions import pose_to_arrays

    launch('ocm_sim', 'sim_node', '--ros-args', '-p', 'task:=b')
    launch('ocm_perception', 'perception_node', '--ros-args', '-p', 'task:=b')
    scenes = Scenes(ros_session)
    wait_for_service(ros_session, ResetWorld, '/ocm/sim/reset_world', timeout_s=90.0)
    reset = ros_session.call_service(ResetWorld, '/ocm/sim/reset_world',
                                     ResetWorld.Request(seed=5), timeout_s=60.0)
    assert reset.success, reset.error_msg
    truth = reset.scene
    msg = scenes.wait(lambda m: m.world_id == truth.world_id and m.episode == truth.episode,
                      60.0, 'the scene of the reset episode')
    assert [o.id for o in msg.objects] == [o.id for o in truth.objects]
    got_p, got_q = _poses(msg)
    want_p, want_q = _poses(truth)
    np.testing.assert_allclose(got_p, want_p, atol=1e-6)
    assert _same_rotations(got_q, want_q, 1e-6)
    ee_got, ee_want = pose_to_arrays(msg.ee_pose), pose_to_arrays(truth.ee_pose)
    np.testing.assert_allclose(ee_got[0], ee_want[0], atol=1e-6)
    assert _same_rotations([ee_got[1]], [ee_want[1]], 1e-6)
    assert (msg.gripper_closed, msg.held_object_id) == (truth.gripper_closed,
                                                        truth.held_object_id)
    assert msg.commands_done == truth.commands_done  # the reset reply counts them too
    assert not msg.stale and list(msg.missing_object_ids) == []


def test_the_scene_carries_the_commands_done_that_both_inputs_have_seen(graph):
    """Lockstep for clients that wait for "the scene after my command": commands_done is
    the smaller count of detections and arm state, a scene goes out as soon as the arm
    state catches up, and inputs of different episodes reflect no command (0)."""
    task, scene, sim, scenes, proc = graph
    scenes.wait(lambda m: True, 60.0)
    with sim.lock:
        sim.commands_done = 7
    scenes.wait(lambda m: m.commands_done == 7, 10.0, 'commands_done 7')
    # The arm state lags behind the detections: the scene shows the older command.
    with sim.lock:
        sim.commands_done, sim.arm_commands_done = 9, 8
    lagging = scenes.wait(lambda m: m.commands_done == 8, 10.0, 'commands_done 8')
    # The arm state catches up, nothing else changes: a scene that says 9.
    with sim.lock:
        sim.arm_commands_done = None
    caught_up = scenes.wait(lambda m: m.commands_done == 9, 10.0, 'commands_done 9')
    assert caught_up.seq > lagging.seq
    assert all(m.commands_done <= 9 for m in scenes.received)
    # Detections of a new episode with the arm state from before: not counted.
    with sim.lock:
        sim.episode, sim.arm_episode = 5, 4
    mixed = scenes.wait(lambda m: m.episode == 5, 10.0, 'episode 5')
    assert mixed.commands_done == 0
    with sim.lock:
        sim.arm_episode = None
    scenes.wait(lambda m: m.episode == 5 and m.commands_done == 9, 10.0,
                'episode 5 with both inputs')
    assert proc.alive()
