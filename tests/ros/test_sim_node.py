"""The sim node's contract on its own: camera, arm driver and reset over real DDS."""
from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from harness.processes import wait_for_service, wait_until

pytestmark = pytest.mark.ros

NS = '/ocm'
TRAJECTORY = f'{NS}/arm/follow_joint_trajectory'


class Recorder:
    """Keeps every message of one topic (thread-safe)."""

    def __init__(self, session, msg_type, topic: str, qos) -> None:
        self.messages: list = []
        self.arrivals: list[float] = []
        self._lock = threading.Lock()
        self.subscription = session.node.create_subscription(
            msg_type, topic, self._on_message, qos, callback_group=session.callback_group)

    def _on_message(self, msg) -> None:
        with self._lock:
            self.messages.append(msg)
            self.arrivals.append(time.monotonic())

    def snapshot(self) -> list:
        with self._lock:
            return list(self.messages)

    def latest(self):
        with self._lock:
            return self.messages[-1] if self.messages else None

    def wait_for(self, predicate, timeout_s: float = 10.0):
        """The first message received from now on (or already) that satisfies
        ``predicate``; fails the test after ``timeout_s``."""
        found = []

        def check() -> bool:
            for msg in self.snapshot():
                if predicate(msg):
                    found.append(msg)
                    return True
            return False

        assert wait_until(check, timeout_s), 'no matching message arrived'
        return found[0]


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


@pytest.fixture
def sim(launch, ros_session):
    """Start a sim node for task b; returns a function that starts one with extra
    parameters (the first call without it starts the default one)."""
    from ocm_interfaces.srv import ResetWorld

    started = {}

    def start(*params: str):
        args = ['--ros-args', '-p', 'task:=b']
        for param in params:
            args += ['-p', param]
        started['proc'] = launch('ocm_sim', 'sim_node', *args)
        wait_for_service(ros_session, ResetWorld, f'{NS}/sim/reset_world')
        return started['proc']

    return start


def reset(session, seed: int):
    from ocm_interfaces.srv import ResetWorld

    return session.call_service(ResetWorld, f'{NS}/sim/reset_world', ResetWorld.Request(seed=seed))


def set_suction(session, on: bool):
    from ocm_interfaces.srv import SetSuction

    return session.call_service(SetSuction, f'{NS}/arm/set_suction', SetSuction.Request(on=on))


def goal_msg(names, positions, times, stop_on_contact: bool = False):
    from ocm_interfaces.action import FollowJointTrajectory

    return FollowJointTrajectory.Goal(
        joint_names=list(names), positions=[float(v) for v in np.ravel(positions)],
        time_from_start=[float(t) for t in times], stop_on_contact=stop_on_contact)


def follow(session, goal, feedback=None, timeout_s: float = 60.0):
    from ocm_interfaces.action import FollowJointTrajectory

    return session.send_goal(FollowJointTrajectory, TRAJECTORY, goal, timeout_s=timeout_s,
                             feedback=feedback)


def arm_recorder(session):
    from ocm_interfaces.msg import ArmState
    from ocm_ros.qos import SENSOR_DATA_QOS

    return Recorder(session, ArmState, f'{NS}/arm/state', SENSOR_DATA_QOS)


def detections_recorder(session):
    from ocm_interfaces.msg import ObjectDetections
    from ocm_ros.qos import SENSOR_DATA_QOS

    return Recorder(session, ObjectDetections, f'{NS}/camera/detections', SENSOR_DATA_QOS)


def joint_names():
    from ocm_sim.ur5_description import ARM_JOINT_NAMES

    return ARM_JOINT_NAMES


def test_detections_at_the_rate_in_the_camera_frame_equal_the_ground_truth(sim, ros_session):
    from rosgraph_msgs.msg import Clock
    from visualization_msgs.msg import MarkerArray

    from ocm_core import frames
    from ocm_core.transforms import quat_to_matrix_wxyz
    from ocm_ros.msg_conversions import pose_to_arrays
    from ocm_ros.qos import LATCHED_STATE_QOS, SENSOR_DATA_QOS

    rate = 20.0
    sim(f'detection_rate_hz:={rate}')
    detections = detections_recorder(ros_session)
    arm = arm_recorder(ros_session)
    clock = Recorder(ros_session, Clock, '/clock', SENSOR_DATA_QOS)
    reply = reset(ros_session, 7)
    assert reply.success and reply.seed == 7, reply.error_msg
    assert reply.scene.header.frame_id == frames.BASE_FRAME and reply.scene.episode == 1
    first = detections.wait_for(lambda m: m.episode == 1)
    window_s = 3.0
    time.sleep(window_s)
    msgs = [m for m in detections.snapshot() if m.episode == 1]
    # A steady rate (wall clock): 60 expected in 3 s; a loaded 2-core machine may lag.
    # A steady stream, never a flood. The lower bound is loose: a busy 2-core CI machine
    # can starve the publisher's timer (6 messages in 3 s once); rates belong in bench/.
    assert 3 <= len(msgs) <= 1.25 * rate * window_s + 2, len(msgs)
    seqs = [m.seq for m in msgs]
    assert all(b > a for a, b in zip(seqs, seqs[1:])), seqs
    # The world is at rest between commands: every stamp is the reset's sim time.
    assert {stamp_s(m.header.stamp) for m in msgs} == {stamp_s(reply.scene.header.stamp)}
    assert first.world_id == reply.scene.world_id and len(first.world_id) == 32
    assert first.header.frame_id == frames.CAMERA_FRAME
    assert first.commands_done == 0

    base_from_camera = frames.kinect_in_base()
    truth = {o.id: pose_to_arrays(o.pose) for o in reply.scene.objects}
    assert list(first.ids) == list(truth)
    for object_id, pose in zip(first.ids, first.poses):
        p_cam, q_cam = pose_to_arrays(pose)
        p, q = frames.transform_poses(base_from_camera, p_cam, q_cam)
        assert np.allclose(p[0], truth[object_id][0], atol=1e-6), object_id
        assert np.allclose(quat_to_matrix_wxyz(q[0]), quat_to_matrix_wxyz(truth[object_id][1]),
                           atol=1e-6), object_id
    # The camera looks down from above: every object lies in front of it.
    assert all(pose.position.z > 0.5 for pose in first.poses)

    state = arm.wait_for(lambda m: m.episode == 1)
    assert list(state.joint_names) == list(joint_names())
    ee = pose_to_arrays(state.ee_pose)[0]
    assert np.allclose(ee, pose_to_arrays(reply.scene.ee_pose)[0], atol=1e-9)
    assert not state.suction_on and not state.vacuum_seal
    ticks = clock.wait_for(lambda m: stamp_s(m.clock) == stamp_s(reply.scene.header.stamp))
    assert ticks is not None
    markers = Recorder(ros_session, MarkerArray, f'{NS}/sim/markers', LATCHED_STATE_QOS)
    latched = markers.wait_for(lambda m: len(m.markers) == len(truth))
    for marker, obj in zip(latched.markers, reply.scene.objects):
        assert marker.header.frame_id == frames.BASE_FRAME
        assert marker.scale.z == pytest.approx(obj.size.z)
        assert abs(marker.pose.position.x - obj.pose.position.x) < 1e-9


def test_reset_with_a_seed_is_reproducible_and_bad_seeds_are_refused(sim, ros_session):
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.msg_conversions import msg_to_scene

    sim()
    first = reset(ros_session, 5)
    other = reset(ros_session, 9)
    again = reset(ros_session, 5)
    assert first.success and other.success and again.success
    a, b, c = (msg_to_scene(r.scene) for r in (first, other, again))
    assert np.array_equal(a.positions, c.positions)
    assert np.array_equal(a.quaternions, c.quaternions)
    assert not np.allclose(a.positions, b.positions)
    assert [r.scene.episode for r in (first, other, again)] == [1, 2, 3]
    # The sim time never goes back across resets.
    stamps = [stamp_s(r.scene.header.stamp) for r in (first, other, again)]
    assert stamps == sorted(stamps) and stamps[0] < stamps[-1]
    following = reset(ros_session, -1)
    assert following.success and following.seed == 6
    bad = reset(ros_session, -7)
    assert not bad.success and bad.error_code == ResetWorld.Response.FAILED
    assert '-7' in bad.error_msg
    assert reset(ros_session, 5).success


def test_a_trajectory_moves_the_arm_with_feedback(sim, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import FollowJointTrajectory

    sim()
    arm = arm_recorder(ros_session)
    detections = detections_recorder(ros_session)
    assert reset(ros_session, 3).success
    start = np.array(arm.wait_for(lambda m: m.episode == 1).joint_positions)
    before = detections.wait_for(lambda m: m.episode == 1)
    target = start + np.array([0.3, -0.15, 0.2, 0.0, 0.0, 0.4])
    # Names in another order than the chain: the goal's order is honoured.
    names = list(joint_names())[::-1]
    feedback: list = []
    status, result = follow(ros_session, goal_msg(names, [target[::-1]], [2.0]),
                            feedback=feedback.append)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.error_msg
    assert result.success and result.error_code == FollowJointTrajectory.Result.SUCCESSFUL
    assert np.allclose(result.final_positions, target, atol=3e-3)
    assert 2.0 <= result.duration < 2.6
    # Feedback and result travel on separate topics: the last feedback may come after.
    wait_until(lambda: feedback and feedback[-1].progress == 1.0, 5.0)
    progress = [f.progress for f in feedback]
    assert len(progress) >= 10 and progress == sorted(progress) and progress[-1] == 1.0
    assert all(len(f.joint_positions) == 6 for f in feedback)
    after = arm.wait_for(lambda m: m.commands_done == 1)
    assert np.allclose(after.joint_positions, target, atol=3e-3)
    moved = detections.wait_for(lambda m: m.commands_done == 1)
    assert moved.seq > before.seq
    assert stamp_s(moved.header.stamp) - stamp_s(before.header.stamp) == pytest.approx(
        result.duration, abs=1e-6)


def test_cancel_mid_trajectory_stops_the_arm_and_busy_commands_are_refused(sim, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import FollowJointTrajectory
    from ocm_interfaces.srv import ResetWorld, SetSuction

    sim('real_time_factor:=1.0')  # a 4 s trajectory takes 4 s of wall time
    arm = arm_recorder(ros_session)
    start = np.array(arm.wait_for(lambda m: True).joint_positions)
    target = start + np.array([1.2, 0.0, 0.0, 0.0, 0.0, 0.0])
    client = ros_session._client('action', FollowJointTrajectory, TRAJECTORY)
    assert ros_session.wait_until_ready(client, 10.0)
    moving = threading.Event()
    feedback: list = []

    def on_feedback(msg) -> None:
        feedback.append(msg.feedback)
        if msg.feedback.progress > 0.05:
            moving.set()

    sent = client.send_goal_async(goal_msg(joint_names(), [target], [4.0]),
                                  feedback_callback=on_feedback)
    assert wait_until(sent.done, 10.0)
    handle = sent.result()
    assert handle.accepted
    result_future = handle.get_result_async()
    assert moving.wait(10.0), 'no feedback from the moving arm'
    # While it moves, the arm refuses other commands with BUSY.
    busy_suction = set_suction(ros_session, True)
    assert busy_suction.error_code == SetSuction.Response.BUSY and 'busy' in busy_suction.error_msg
    busy_reset = reset(ros_session, 1)
    assert busy_reset.error_code == ResetWorld.Response.BUSY
    status, busy_goal = follow(ros_session, goal_msg(joint_names(), [start], [1.0]))
    assert status == GoalStatus.STATUS_ABORTED
    assert busy_goal.error_code == FollowJointTrajectory.Result.BUSY
    cancel = handle.cancel_goal_async()
    assert wait_until(cancel.done, 10.0)
    assert wait_until(result_future.done, 10.0)
    response = result_future.result()
    assert response.status == GoalStatus.STATUS_CANCELED
    result = response.result
    assert result.error_code == FollowJointTrajectory.Result.CANCELED and not result.success
    stopped_at = result.final_positions[0]
    assert start[0] + 0.05 < stopped_at < target[0] - 0.05, (start[0], stopped_at, target[0])
    assert result.duration < 3.9
    # Stopped and at rest: the arm state shows the same angles from now on.
    first = arm.wait_for(lambda m: m.commands_done == 1)
    time.sleep(0.5)
    later = arm.latest()
    assert later.seq > first.seq
    assert np.allclose(later.joint_positions, first.joint_positions, atol=1e-12)
    assert abs(first.joint_positions[0] - stopped_at) < 0.02
    # And it serves the next goal.
    status, back = follow(ros_session, goal_msg(joint_names(), [start], [2.0]))
    assert status == GoalStatus.STATUS_SUCCEEDED and back.success, back.error_msg


def test_bad_goals_get_clear_errors_and_the_node_keeps_serving(sim, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import FollowJointTrajectory

    proc = sim()
    arm = arm_recorder(ros_session)
    start = np.array(arm.wait_for(lambda m: True).joint_positions)
    names = list(joint_names())
    ok = start + 0.1
    Result = FollowJointTrajectory.Result  # noqa: N806 - the type's name
    cases = [
        (goal_msg(['a', 'b', 'c', 'd', 'e', 'f'], [ok], [1.0]), Result.INVALID_JOINTS,
         'joint_names'),
        (goal_msg(names[:5] + names[:1], [ok], [1.0]), Result.INVALID_JOINTS, 'each once'),
        (goal_msg(names + ['x' * 300], [np.append(ok, 0.0)], [1.0]), Result.INVALID_JOINTS,
         'joint_names'),
        (goal_msg(names, [np.where(np.arange(6) == 2, math.nan, ok)], [1.0]),
         Result.INVALID_GOAL, 'NaN'),
        (goal_msg(names, [ok], [math.inf]), Result.INVALID_GOAL, 'NaN or inf'),
        (goal_msg(names, [ok, ok], [1.0]), Result.INVALID_GOAL, 'positions must hold'),
        (goal_msg(names, [ok], []), Result.INVALID_GOAL, 'waypoints'),
        (goal_msg(names, np.tile(ok, (10_001, 1)), np.arange(1, 10_002) * 0.01),
         Result.INVALID_GOAL, 'waypoints'),
        (goal_msg(names, [ok, ok + 0.1], [2.0, 1.0]), Result.INVALID_GOAL, 'increase'),
        (goal_msg(names, [ok], [1e6]), Result.INVALID_GOAL, 'limit'),
        (goal_msg(names, [np.full(6, 7.0)], [100.0]), Result.INVALID_JOINTS, 'outside'),
        (goal_msg(names, [start + 1.0], [0.01]), Result.INVALID_JOINTS, 'rad/s'),
        (goal_msg(names, [start + 1.0], [0.0]), Result.INVALID_GOAL, 'start tolerance'),
    ]
    for goal, code, text in cases:
        status, result = follow(ros_session, goal)
        assert status == GoalStatus.STATUS_ABORTED, text
        assert result.error_code == code and not result.success, (text, result.error_msg)
        assert text in result.error_msg, result.error_msg
        assert len(result.error_msg) < 1000
    assert proc.alive()
    # Nothing moved, nothing was counted as a command.
    state = arm.latest()
    assert state.commands_done == 0 and np.allclose(state.joint_positions, start, atol=1e-9)
    status, result = follow(ros_session, goal_msg(names, [ok], [1.0]))
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.error_msg


def test_suction_after_a_guarded_descent_holds_the_block(sim, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_core import cell
    from ocm_interfaces.action import FollowJointTrajectory
    from ocm_ros.msg_conversions import pose_to_arrays
    from ocm_skills.ik import IKSolver

    sim()
    arm = arm_recorder(ros_session)
    detections = detections_recorder(ros_session)
    reply = reset(ros_session, 4)
    assert reply.success
    block = next(o for o in reply.scene.objects if o.id == 'yellow_cube')
    position = pose_to_arrays(block.pose)[0]
    top = position[2] + 0.5 * block.size.z
    start = np.array(arm.wait_for(lambda m: m.episode == 1).joint_positions)
    ik = IKSolver()
    try:
        down = np.array(cell.EE_DOWN_QUATERNION)
        hover = ik.solve([position[0], position[1], top + 0.06], down, start)
        assert hover.success
        # Straight down at 5 cm/s to 1 cm below the top face: contact must stop it.
        heights = np.linspace(top + 0.06, top - 0.01, 15)
        path, q = [], hover.q
        for z in heights[1:]:
            res = ik.solve([position[0], position[1], z], down, q)
            assert res.success
            q = res.q
            path.append(q)
    finally:
        ik.close()
    names = joint_names()
    status, result = follow(ros_session, goal_msg(names, [hover.q], [3.0]))
    assert status == GoalStatus.STATUS_SUCCEEDED, result.error_msg
    times = 0.1 * np.arange(1, len(path) + 1)
    status, result = follow(ros_session, goal_msg(names, path, times, stop_on_contact=True))
    assert status == GoalStatus.STATUS_SUCCEEDED, result.error_msg
    assert result.error_code == FollowJointTrajectory.Result.STOPPED_ON_CONTACT
    assert 0.5 < result.duration < times[-1]
    tcp = pose_to_arrays(arm.wait_for(lambda m: m.commands_done == 2).ee_pose)[0]
    assert abs(tcp[2] - top) < 0.005, (tcp[2], top)
    sealed = set_suction(ros_session, True)
    assert sealed.success and sealed.vacuum_seal, sealed.error_msg
    status, result = follow(ros_session, goal_msg(names, [hover.q], [1.5]))
    assert status == GoalStatus.STATUS_SUCCEEDED, result.error_msg
    state = arm.wait_for(lambda m: m.commands_done == 4)
    assert state.suction_on and state.vacuum_seal
    lifted = detections.wait_for(lambda m: m.commands_done == 4)
    k = list(lifted.ids).index('yellow_cube')
    # Camera z points down: the lifted block is about 6 cm nearer to the camera.
    rest = detections.wait_for(lambda m: m.episode == 1 and m.commands_done == 0)
    assert rest.poses[k].position.z - lifted.poses[k].position.z == pytest.approx(0.06,
                                                                                 abs=0.01)
    released = set_suction(ros_session, False)
    assert released.success and not released.vacuum_seal


def test_a_bad_parameter_at_start_is_refused_with_a_clear_message(launch):
    proc = launch('ocm_sim', 'sim_node', '--ros-args', '-p', 'detection_rate_hz:=0.0')
    assert wait_until(lambda: not proc.alive(), 30.0)
    assert proc.popen.returncode == 2
    assert 'detection_rate_hz' in proc.output()


def test_camera_images_with_camera_info_when_asked(sim, ros_session):
    from sensor_msgs.msg import CameraInfo, Image

    from ocm_core import frames
    from ocm_ros.qos import SENSOR_DATA_QOS
    from ocm_sim.camera import overhead_kinect

    sim('publish_images:=true', 'image_scale:=0.1', 'image_rate_hz:=2.0')
    rgb = Recorder(ros_session, Image, f'{NS}/camera/rgb/image_raw', SENSOR_DATA_QOS)
    depth = Recorder(ros_session, Image, f'{NS}/camera/depth/image_raw', SENSOR_DATA_QOS)
    info = Recorder(ros_session, CameraInfo, f'{NS}/camera/rgb/camera_info', SENSOR_DATA_QOS)
    k = overhead_kinect(0.1).intrinsics
    image = rgb.wait_for(lambda m: True, 30.0)
    assert (image.width, image.height, image.encoding) == (k.width, k.height, 'rgb8')
    assert len(image.data) == 3 * k.width * k.height
    assert image.header.frame_id == frames.CAMERA_FRAME
    metres = depth.wait_for(lambda m: True, 30.0)
    assert metres.encoding == '32FC1'
    values = np.frombuffer(bytes(metres.data), dtype=np.float32)
    # The table top lies 1 m below the camera; objects stand up to ~10 cm on it.
    assert 0.85 < float(np.median(values)) < 1.05
    calibration = info.wait_for(lambda m: True, 30.0)
    assert np.allclose(np.reshape(calibration.k, (3, 3)), k.matrix())


def test_every_command_publishes_the_state_after_it_at_once_and_counts_never_go_back(
        sim, ros_session):
    """The end of a command publishes the arm state and the detections of that command
    itself, not at the next tick: at 0.5 Hz ticks, five quick suction switches still
    show every count 1..5, in order, on both topics (a lockstep client waits for them)."""
    sim('detection_rate_hz:=0.5')
    arm = arm_recorder(ros_session)
    detections = detections_recorder(ros_session)
    first = reset(ros_session, 3)
    assert first.success, first.error_msg
    base = first.scene.commands_done
    arm.wait_for(lambda m: m.commands_done == base and m.episode == first.scene.episode)
    for k in range(5):
        answer = set_suction(ros_session, on=k % 2 == 0)
        assert answer.success, answer.error_msg
    for recorder in (arm, detections):
        recorder.wait_for(lambda m: m.commands_done == base + 5)
        counts = [m.commands_done for m in recorder.snapshot()
                  if m.episode == first.scene.episode]
        assert counts == sorted(counts), counts  # never backwards
        assert set(range(base + 1, base + 6)) <= set(counts), counts
