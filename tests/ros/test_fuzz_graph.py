"""Fuzzing the graph's device nodes: the sim node's arm driver and reset, and the
perception node's inputs (issue 10, "Faults and bad input").

Seeded random and mutated requests (``OCM_FUZZ_GRAPH_REQUESTS`` per stream overrides the
count, ``OCM_FUZZ_SEED`` the seed): trajectory goals with wrong joint names, lengths,
NaN/inf, huge arrays, non-increasing times, out-of-limit positions, from two streams at
once (BUSY answers) and with cancels before and during the motion; suction switches;
resets with huge and negative seeds; and garbage published on the perception node's
inputs ``ocm/camera/detections`` and ``ocm/arm/state`` (unknown ids, NaN poses, huge
arrays, mismatched lengths, other worlds, negative and huge stamps). Then both nodes
must still run and serve: a valid trajectory moves the arm, and the perception node
publishes the correct scene of a reset.

The rules of ``test_fuzz.py`` (whose generator and checks this file reuses): every call
answered, no node dies, success flag agrees with the error code, error messages bounded.
"""
from __future__ import annotations

import math
import os
import random
import threading
import time

import numpy as np
import pytest
from test_fuzz import _check_answer, _run_stream, CALL_TIMEOUT_S, describe, Fuzzer, Stream

from harness.processes import wait_for_service, wait_until
from ocm_ros.client import RosCallError, wait_future

pytestmark = pytest.mark.ros

#: Requests per stream (6 streams); the default keeps the file well under 90 s.
REQUESTS_PER_STREAM = int(os.environ.get('OCM_FUZZ_GRAPH_REQUESTS', '60'))
SEED = int(os.environ.get('OCM_FUZZ_SEED', '20261215'))
TRAJECTORY = '/ocm/arm/follow_joint_trajectory'
DETECTIONS = '/ocm/camera/detections'
ARM_STATE = '/ocm/arm/state'
TASK_IDS = ['red_cube', 'yellow_cube', 'green_block', 'blue_block']


def _joint_names():
    from ocm_sim.ur5_description import ARM_JOINT_NAMES

    return list(ARM_JOINT_NAMES)


def _home():
    """The arm's angles after a reset (read from a real world once)."""
    from ocm_core.task import load_task
    from ocm_sim.world import World

    world = World(load_task('b'))
    try:
        world.reset(seed=0, settle_time=0.0)
        return np.array(world.joint_positions())
    finally:
        world.close()


class GraphFuzzer(Fuzzer):
    """`test_fuzz.Fuzzer` plus trajectory goals and perception inputs."""

    def __init__(self, seed: int, home: np.ndarray, valid_scene=None) -> None:
        super().__init__(seed, valid_scene)
        self.home = home

    def valid_goal(self, duration_s: float | None = None):
        """A short, slow trajectory near home (valid from wherever near home the arm is)."""
        from ocm_interfaces.action import FollowJointTrajectory

        rng = self.rng
        n = rng.randint(1, 4)
        duration = duration_s or rng.uniform(0.3, 1.0)
        times = [duration * (k + 1) / n for k in range(n)]
        positions = [self.home + np.array([rng.uniform(-0.15, 0.15) for _ in range(6)])
                     for _ in range(n)]
        return FollowJointTrajectory.Goal(
            joint_names=_joint_names(), positions=[float(v) for v in np.ravel(positions)],
            time_from_start=times, stop_on_contact=rng.random() < 0.2)

    def goal(self):
        """A valid goal, or one with one to three things broken."""
        rng = self.rng
        goal = self.valid_goal()
        if rng.random() < 0.2:
            return goal
        for _ in range(rng.randint(1, 3)):
            self._break_goal(goal)
        return goal

    def _break_goal(self, goal) -> None:
        rng = self.rng
        names = list(goal.joint_names)
        positions = list(goal.positions)
        times = list(goal.time_from_start)
        # A goal already emptied takes only the mutations that index nothing.
        choice = rng.randrange(12) if names and positions and times else rng.choice([10, 11])
        if choice == 0:  # names: missing, extra, duplicated, unknown, garbage
            k = rng.randrange(len(names))
            names = rng.choice([names[:k] + names[k + 1:], names + [names[k]],
                                names[:k] + [self.string(['elbow_joint', 'x'])] + names[k + 1:],
                                [self.string(_joint_names()) for _ in range(
                                    rng.choice([0, 6, 7, 65, 1000]))]])
        elif choice == 1:  # shuffled names: still valid, other order of the angles
            rng.shuffle(names)
        elif choice == 2:  # lengths that do not match
            positions = positions[:rng.randrange(len(positions))] if rng.random() < 0.5 \
                else positions + [0.0] * rng.randint(1, 7)
        elif choice == 3:
            times = times[:-1] if rng.random() < 0.5 else times + [times[-1] + 0.1]
        elif choice == 4 and positions:  # NaN, inf, huge
            positions[rng.randrange(len(positions))] = self.real()
        elif choice == 5:
            times[rng.randrange(len(times))] = self.real()
        elif choice == 6:  # times not increasing, negative, zero, longer than the limit
            times = rng.choice([times[::-1], [0.0] * len(times), [-t for t in times],
                                [t + 1e6 for t in times], [t + 600.5 for t in times],
                                [times[0]] * len(times)])
        elif choice == 7:  # out of the joint limits
            j = rng.randrange(len(positions))
            positions[j] = rng.choice([7.0, -7.0, 3.2, 6.2832, 1e300, -1e300])
        elif choice == 8:  # too fast
            times = [t * rng.choice([1e-3, 1e-9, 1e-300]) for t in times]
        elif choice == 9:  # a first waypoint at t = 0 far from the arm
            times = [0.0] + [t + 0.1 for t in times[1:]]
            positions[0] += 1.0
        elif choice == 10:  # huge arrays
            n = rng.choice([10_000, 10_001, 50_000])
            times = [0.001 * (k + 1) for k in range(n)]
            positions = list(np.repeat(self.home[None, :], rng.choice([n, n - 1]), axis=0)
                             .ravel())
        else:  # empty
            which = rng.randrange(3)
            names, positions, times = (([] if which == 0 else names),
                                       ([] if which == 1 else positions),
                                       ([] if which == 2 else times))
        goal.joint_names, goal.positions, goal.time_from_start = names, positions, times

    # -- perception inputs ------------------------------------------------------------
    def stamp(self):
        from builtin_interfaces.msg import Time

        rng = self.rng
        return Time(sec=rng.choice([0, 1, 100, -1, -2**31, 2**31 - 1, rng.randint(-10, 10)]),
                    nanosec=rng.choice([0, 1, 999_999_999, 2**32 - 1]))

    def detections(self, world_id: str):
        from geometry_msgs.msg import Pose

        from ocm_core.frames import CAMERA_FRAME
        from ocm_interfaces.msg import ObjectDetections

        rng = self.rng
        if self.valid_scene is not None and rng.random() < 0.5:
            return self._mutated_detections()
        msg = ObjectDetections()
        msg.header.stamp = self.stamp()
        msg.header.frame_id = rng.choice([CAMERA_FRAME, CAMERA_FRAME, '', 'base_link',
                                          self.string(['x'])])
        msg.seq = self.rng.choice([0, 1, 2**64 - 1])
        msg.world_id = rng.choice([world_id, world_id, '', 'other', self.string([world_id])])
        msg.episode = self.uint32()
        msg.commands_done = rng.choice([0, 1, 2**64 - 1])
        count = rng.choice([0, 1, 4, 5, 64, 65, 1000, 20_000])
        short = count > 10
        msg.ids = [self.name(TASK_IDS + ['ee', ''], short) for _ in range(count)]
        n_poses = count if rng.random() < 0.7 else rng.choice([0, count + 1, max(0, count - 1)])
        poses = [Pose() for _ in range(n_poses)]
        for pose in poses[:200]:  # the rest stay all-zero (zero quaternions)
            self._random_pose(pose)
        msg.poses = poses
        return msg

    def _mutated_detections(self):
        """The sim's detections of the valid scene (its world, all objects seen: the
        tracker builds a scene from them) with a random stamp, episode and a few faults."""
        from ocm_core import frames
        from ocm_interfaces.msg import ObjectDetections
        from ocm_ros.msg_conversions import arrays_to_pose, pose_to_arrays

        rng = self.rng
        scene = self.valid_scene
        camera_from_base = frames.invert(frames.kinect_in_base())
        msg = ObjectDetections(world_id=scene.world_id, episode=self.uint32(),
                               commands_done=rng.choice([0, 1, 2**64 - 1]))
        msg.header.stamp = self.stamp()
        msg.header.frame_id = frames.CAMERA_FRAME
        for obj in scene.objects:
            p, q = frames.transform_poses(camera_from_base, *pose_to_arrays(obj.pose))
            msg.ids.append(obj.id)
            msg.poses.append(arrays_to_pose(p[0], q[0]))
        for _ in range(rng.randint(0, 2)):
            k = rng.randrange(len(msg.ids))
            roll = rng.randrange(4)
            if roll == 0:
                setattr(msg.poses[k].position, rng.choice('xyz'), self.real())
            elif roll == 1:
                setattr(msg.poses[k].orientation, rng.choice('wxyz'), self.real())
            elif roll == 2:
                msg.ids = list(msg.ids) + [msg.ids[k]]
                msg.poses = list(msg.poses) + [msg.poses[k]]
            else:
                msg.ids = list(msg.ids) + [self.string(TASK_IDS)]
                msg.poses = list(msg.poses) + [msg.poses[k]]
        return msg

    def arm_state(self, world_id: str):
        from ocm_interfaces.msg import ArmState

        rng = self.rng
        msg = ArmState()
        msg.header.stamp = self.stamp()
        msg.header.frame_id = rng.choice(['base_link', '', self.string(['x'])])
        msg.world_id = rng.choice([world_id, world_id, '', 'other', self.string([world_id])])
        msg.episode = self.uint32()
        msg.commands_done = rng.choice([0, 1, 2**64 - 1])
        count = rng.choice([0, 6, 7, 10_000])
        msg.joint_names = [self.name(_joint_names(), True) for _ in range(min(count, 50))]
        msg.joint_positions = [self.real() for _ in range(count)]
        self._random_pose(msg.ee_pose)
        msg.suction_on = rng.random() < 0.5
        msg.vacuum_seal = rng.random() < 0.5
        return msg


def _cancel_stream(stream: Stream, fuzzer: GraphFuzzer, session, sim) -> None:
    """Valid goals canceled at once (before they run) or after a random delay (during)."""
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import FollowJointTrajectory

    client = session._client('action', FollowJointTrajectory, TRAJECTORY)
    for _ in range(REQUESTS_PER_STREAM):
        if not sim.alive():
            stream.counts['not_sent_node_dead'] += 1
            continue
        goal = fuzzer.valid_goal(duration_s=fuzzer.rng.uniform(0.5, 2.0))
        stream.in_flight = describe(goal)
        try:
            handle = wait_future(client.send_goal_async(goal), CALL_TIMEOUT_S, 'goal')
            if not handle.accepted:
                stream.counts['rejected'] += 1
                continue
            result = handle.get_result_async()
            delay = fuzzer.rng.choice([0.0, 0.0, 0.001, 0.01, 0.05, 0.2])
            if delay:
                time.sleep(delay)
            cancel = wait_future(handle.cancel_goal_async(), CALL_TIMEOUT_S, 'cancel')
            stream.counts[f'cancel_answer_{len(cancel.goals_canceling)}'] += 1
            answer = wait_future(result, CALL_TIMEOUT_S, 'result of a canceled goal')
        except RosCallError as err:
            stream.counts['unanswered'] += 1
            stream.problem(f'no answer to {stream.in_flight} (cancel): {err}')
            continue
        stream.counts[f'status_{answer.status}'] += 1
        if answer.status == GoalStatus.STATUS_UNKNOWN:  # an empty result: the goal was lost
            stream.counts['unanswered'] += 1
            stream.problem(f'result lost (STATUS_UNKNOWN) for {stream.in_flight}')
            continue
        code = answer.result.error_code
        if answer.status == GoalStatus.STATUS_CANCELED and \
                code != FollowJointTrajectory.Result.CANCELED:
            stream.problem(f'status CANCELED with error_code {code}')
        _check_answer(stream, goal, answer.result)
    stream.in_flight = ''


def _publish_stream(stream: Stream, publisher, make, world_id, perception) -> None:
    """Publish ``make(world_id)`` messages (no answer to check: the node must live)."""
    for _ in range(REQUESTS_PER_STREAM):
        if not perception.alive():
            stream.counts['not_sent_node_dead'] += 1
            continue
        try:
            publisher.publish(make(world_id))
        except Exception as err:  # noqa: BLE001 - the message could not even be sent
            stream.counts['unsendable'] += 1
            stream.problem(f'could not publish: {type(err).__name__}: {err}')
            continue
        stream.counts['published'] += 1
        time.sleep(0.005)


def _perceived_scene(session):
    from ocm_interfaces.msg import SceneState
    from ocm_ros.qos import LATCHED_STATE_QOS

    received: list = []
    session.node.create_subscription(SceneState, '/ocm/perception/scene', received.append,
                                     LATCHED_STATE_QOS, callback_group=session.callback_group)
    return received


@pytest.mark.timeout(240)
def test_fuzzed_device_requests_get_answers_and_the_nodes_keep_serving(launch, ros_session):
    from action_msgs.msg import GoalStatus

    from ocm_interfaces.action import FollowJointTrajectory
    from ocm_interfaces.msg import ArmState, ObjectDetections
    from ocm_interfaces.srv import ResetWorld, SetSuction
    from ocm_ros.msg_conversions import pose_to_arrays
    from ocm_ros.qos import SENSOR_DATA_QOS

    sim = launch('ocm_sim', 'sim_node', '--ros-args', '-p', 'task:=b')
    perception = launch('ocm_perception', 'perception_node', '--ros-args', '-p', 'task:=b')
    session = ros_session
    wait_for_service(session, ResetWorld, '/ocm/sim/reset_world', timeout_s=90.0)
    scenes = _perceived_scene(session)
    first = session.call_service(ResetWorld, '/ocm/sim/reset_world', ResetWorld.Request(seed=1))
    assert first.success, first.error_msg
    world_id = first.scene.world_id
    assert wait_until(lambda: any(s.world_id == world_id for s in scenes), 60.0), \
        perception.output()[-3000:]
    home = _home()

    def service(srv, name):
        return lambda request: session.call_service(srv, name, request,
                                                    timeout_s=CALL_TIMEOUT_S,
                                                    process_alive=sim.alive)

    def trajectory(request):
        sent = time.monotonic()
        status, result = session.send_goal(FollowJointTrajectory, TRAJECTORY, request,
                                           timeout_s=CALL_TIMEOUT_S, process_alive=sim.alive,
                                           via_services=True)
        if status == GoalStatus.STATUS_UNKNOWN:  # an empty result: the server lost the goal
            raise RosCallError(f'result lost (STATUS_UNKNOWN) after '
                               f'{time.monotonic() - sent:.2f} s')
        return result

    det_pub = session.node.create_publisher(ObjectDetections, DETECTIONS, SENSOR_DATA_QOS)
    arm_pub = session.node.create_publisher(ArmState, ARM_STATE, SENSOR_DATA_QOS)
    fuzzers = [GraphFuzzer(SEED + k, home, first.scene) for k in range(7)]
    streams = [Stream(name) for name in ('Trajectory1', 'Trajectory2', 'Cancel', 'SetSuction',
                                         'ResetWorld', 'Detections', 'ArmState')]
    requests = REQUESTS_PER_STREAM
    jobs = [
        (_run_stream, (streams[0], fuzzers[0].goal, trajectory, sim, requests)),
        (_run_stream, (streams[1], fuzzers[1].goal, trajectory, sim, requests)),
        (_cancel_stream, (streams[2], fuzzers[2], session, sim)),
        (_run_stream, (streams[3], lambda: SetSuction.Request(on=fuzzers[3].rng.random() < 0.5),
                       service(SetSuction, '/ocm/arm/set_suction'), sim, requests)),
        (_run_stream, (streams[4], lambda: ResetWorld.Request(seed=fuzzers[4].int64()),
                       service(ResetWorld, '/ocm/sim/reset_world'), sim, requests)),
        (_publish_stream, (streams[5], det_pub, fuzzers[5].detections, world_id,
                           perception)),
        (_publish_stream, (streams[6], arm_pub, fuzzers[6].arm_state, world_id,
                           perception)),
    ]
    workers = [threading.Thread(target=target, args=args, daemon=True,
                                name=f'fuzz_{stream.name}')
               for (target, args), stream in zip(jobs, streams)]
    started = time.monotonic()
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(150.0)
    elapsed = time.monotonic() - started
    report = '\n'.join(
        [f'graph fuzz seed {SEED}, {elapsed:.0f} s; sim alive: {sim.alive()}, perception '
         f'alive: {perception.alive()}']
        + [f'  {s.name:12s} {dict(s.counts)}, error codes {dict(sorted(s.codes.items()))}, '
           f'slowest: ' + '; '.join(f'{sec:.2f} s {req[:160]}' for sec, req in s.slowest)
           for s in streams]
        + [f'  {s.name}: {p[:600]}' for s in streams for p in s.problems])
    print(report)
    logs = (f'\n--- sim log tail:\n{sim.output()[-3000:]}\n--- perception log tail:\n'
            f'{perception.output()[-3000:]}')
    assert not any(w.is_alive() for w in workers), f'a fuzz stream hung:\n{report}'
    assert sim.alive() and perception.alive(), report + logs

    for stream in streams:
        if stream.name in ('Detections', 'ArmState'):
            assert stream.counts['published'] == requests, f'{stream.name}:\n{report}'
            continue
        answered = sum(stream.counts[k] for k in ('success', 'failure', 'rejected'))
        assert answered == requests, f'{stream.name}:\n{report}'
        assert not stream.counts['inconsistent'], f'{stream.name}:\n{report}'
        assert not stream.counts['long_error'], f'{stream.name}:\n{report}'
        assert not stream.problems, f'{stream.name}:\n{report}'
    for name in ('Trajectory1', 'Trajectory2', 'ResetWorld'):
        stream = next(s for s in streams if s.name == name)
        assert stream.counts['failure'] > 0 and stream.counts['success'] > 0, \
            f'{name}: the fuzzer found only good or only bad requests:\n{report}'

    # The sim node serves: a reset, then a valid trajectory moves the arm.
    reset = session.call_service(ResetWorld, '/ocm/sim/reset_world',
                                 ResetWorld.Request(seed=7))
    assert reset.success and reset.seed == 7, reset.error_msg
    target = home + np.array([0.3, -0.1, 0.1, 0.0, 0.2, 0.0])
    status, moved = session.send_goal(FollowJointTrajectory, TRAJECTORY,
                                      FollowJointTrajectory.Goal(
                                          joint_names=_joint_names(),
                                          positions=[float(v) for v in target],
                                          time_from_start=[1.0]), timeout_s=60.0)
    assert status == GoalStatus.STATUS_SUCCEEDED and moved.success, moved.error_msg
    assert np.allclose(moved.final_positions, target, atol=0.02), moved.final_positions
    # The perception node serves: the scene of that world, episode and command is the
    # ground truth of the reset (the objects did not move) with the arm's new TCP.
    truth = {o.id: pose_to_arrays(o.pose)[0] for o in reset.scene.objects}

    def correct(scene) -> bool:
        return (scene.world_id == world_id and scene.episode == reset.scene.episode
                and scene.commands_done >= reset.scene.commands_done + 1 and not scene.stale
                and not scene.missing_object_ids
                and [o.id for o in scene.objects] == list(truth)
                and all(np.allclose(pose_to_arrays(o.pose)[0], truth[o.id], atol=1e-3)
                        for o in scene.objects))

    assert wait_until(lambda: any(correct(s) for s in list(scenes)), 30.0), \
        f'no correct scene after the fuzzing; last: {scenes[-1] if scenes else None}' + logs
    good = next(s for s in list(scenes) if correct(s))
    ee = pose_to_arrays(good.ee_pose)[0]
    assert not np.allclose(ee, pose_to_arrays(reset.scene.ee_pose)[0], atol=1e-3)
    assert math.isfinite(float(np.sum(ee)))


def test_a_detection_with_a_negative_stamp_leaves_the_perception_node_running(launch,
                                                                               ros_session):
    """Regression: a detection stamped before 0 (sec is an int32) made the scene's stamp
    a negative rclpy Time; the ValueError escaped the callback and the node exited 2. A
    stamp past the int32 seconds (nanosec > 1e9) wrapped to a negative scene stamp."""
    from ocm_core.frames import CAMERA_FRAME
    from ocm_interfaces.msg import ArmState, ObjectDetections
    from ocm_ros.qos import SENSOR_DATA_QOS

    perception = launch('ocm_perception', 'perception_node', '--ros-args', '-p', 'task:=b')
    scenes = _perceived_scene(ros_session)
    det_pub = ros_session.node.create_publisher(ObjectDetections, DETECTIONS, SENSOR_DATA_QOS)
    arm_pub = ros_session.node.create_publisher(ArmState, ARM_STATE, SENSOR_DATA_QOS)
    assert wait_until(lambda: det_pub.get_subscription_count() and
                      arm_pub.get_subscription_count(), 60.0), perception.output()

    def send(sec: int, episode: int, nanosec: int = 0) -> None:
        from ocm_ros.msg_conversions import arrays_to_pose

        detections = ObjectDetections(ids=list(TASK_IDS), world_id='w', episode=episode)
        detections.header.frame_id = CAMERA_FRAME
        detections.header.stamp.sec = sec
        detections.header.stamp.nanosec = nanosec
        rng = random.Random(episode)
        detections.poses = [arrays_to_pose(np.array([rng.uniform(-0.2, 0.2),
                                                     rng.uniform(-0.2, 0.2), 1.0]),
                                           np.array([0.0, 1.0, 0.0, 0.0]))
                            for _ in TASK_IDS]
        arm = ArmState(world_id='w', episode=episode)
        arm.header.stamp.sec = sec
        arm.ee_pose = arrays_to_pose(np.array([0.4, 0.0, 0.4]), np.array([0.0, 1.0, 0.0, 0.0]))
        arm_pub.publish(arm)
        det_pub.publish(detections)

    def answered(sec: int, episode: int, nanosec: int = 0) -> bool:
        """Send (again: best-effort QoS) until the scene of ``episode`` comes."""
        def seen() -> bool:
            if any(s.episode == episode for s in list(scenes)):
                return True
            send(sec, episode, nanosec)
            return False
        return wait_until(seen, 10.0, period_s=0.2)

    for episode, (sec, nanosec) in enumerate([(-1, 0), (-2**31, 0), (2**31 - 1, 2**32 - 1)],
                                             start=1):
        assert answered(sec, episode, nanosec), \
            f'no scene for stamp ({sec}, {nanosec}):\n{perception.output()[-3000:]}'
        assert perception.alive(), perception.output()[-3000:]
    stamps = {s.episode: s.header.stamp for s in list(scenes)}
    assert (stamps[1].sec, stamps[2].sec) == (0, 0)  # clamped to the epoch
    assert (stamps[3].sec, stamps[3].nanosec) == (2**31 - 1, 0)  # clamped, not wrapped
    assert answered(5, 9), perception.output()[-3000:]
    assert next(s for s in scenes if s.episode == 9).header.stamp.sec == 5
    assert perception.alive()
