"""Sim node: the PyBullet cell, standing in for the Kinect2 and for a UR5 driver.

It owns one `ocm_sim.world.World` of the task and offers what the real cell's devices
offer (names relative to the node's namespace):

- topic ``ocm/camera/detections`` (ocm_interfaces/msg/ObjectDetections, SENSOR_DATA_QOS):
  every object's id and pose in the Kinect2's optical frame (``frames.CAMERA_FRAME``; the
  camera hangs as ``frames.kinect_in_base()`` says), at ``detection_rate_hz``;
- topic ``ocm/arm/state`` (ocm_interfaces/msg/ArmState, SENSOR_DATA_QOS): joints, TCP pose
  in ``base_link``, suction and vacuum switch, at the same rate;
- topic ``/clock`` (rosgraph_msgs/Clock, SENSOR_DATA_QOS) with the sim time, at the same
  rate, when ``publish_clock`` is true;
- topic ``ocm/sim/markers`` (visualization_msgs/MarkerArray, LATCHED_STATE_QOS): one
  marker per object (shape, size, colour) in ``base_link``, at start, after every reset
  and after every command that moved an object (`MARKER_MOVE_TOLERANCE`);
- with ``publish_images``: ``ocm/camera/rgb/image_raw`` (rgb8), ``ocm/camera/depth/
  image_raw`` (32FC1, metres) and ``ocm/camera/rgb/camera_info``, at ``image_rate_hz``;
- service ``ocm/sim/reset_world`` (ocm_interfaces/srv/ResetWorld): objects placed anew by
  the task's sampler from the seed (-1: the previous seed + 1), arm home, suction off;
  the reply carries the ground-truth SceneState in ``base_link``;
- service ``ocm/arm/set_suction`` (ocm_interfaces/srv/SetSuction): the vacuum valve;
- action ``ocm/arm/follow_joint_trajectory`` (ocm_interfaces/action/FollowJointTrajectory):
  the joint trajectory controller, position control at every physics step, with feedback,
  per-goal cancel and guarded moves (``stop_on_contact``).

With ``backend:=abstract`` the world is the abstract model's (`ocm_sim.abstract_world`,
the paper's virtual environment, for fast training over the graph): the same detections,
arm state (no joints: the model has none), markers and reset, but the arm is
skill-level. Instead of the trajectory action and the suction service it serves
``ocm/sim/run_skill`` (ocm_interfaces/srv/RunSkill): one transition of the model, the
same checks and outcome codes as in-process, the scene after it in the reply. Each such
request that reaches the world counts as one command (``commands_done``), whatever its
outcome. The model has no time: its stamps stay at 0 and it publishes no /clock (a clock
standing at 0 would freeze every node with use_sim_time). No camera images (nothing to
render).

Every message stamped by this node carries the sim time, which only runs while a command
runs: the world is at rest between commands, so nothing is simulated that nobody waits
for (training stays fast), and ``real_time_factor`` paces the physics while it runs. The
sim time never goes back: a reset adds the time simulated before it to a base.

Header fields: ``seq`` counts the messages of each publisher, ``world_id`` is a UUID new
at every start, ``episode`` counts resets, ``commands_done`` counts completed arm
commands (trajectories and suction switches). A detection that carries
``commands_done = n`` shows the world after command n.

One command at a time on the arm: a lock guards it. A command that finds the arm busy
gets BUSY (a goal is accepted and aborted with a BUSY result, which carries a reason a
bare rejection could not). Bad goals (joint names that are not the UR5's six, shapes that
do not match, NaN, more than `MAX_WAYPOINTS` waypoints, times that do not increase or
exceed `MAX_TRAJECTORY_S`, positions outside the joint limits or faster than the velocity
limits) are aborted with INVALID_GOAL or INVALID_JOINTS and a message, and the node keeps
serving.

PyBullet is not thread-safe: every access to the world holds the world lock. The thread
that runs a command holds it step by step and serves the publishers' reads between steps
(`WorldJobs`), so the publishers keep their rate while the physics runs flat out.
"""
from __future__ import annotations

from dataclasses import dataclass
import sys
import threading
import time
import uuid

import numpy as np
import pybullet as pb
from rclpy.action import CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ocm_core import frames
from ocm_core.fields import doc_field
from ocm_core.limits import clip_message, clip_text, EPISODE_MODULUS, MAX_SEED
from ocm_core.markov import Outcome
from ocm_core.task import load_task
from ocm_interfaces.action import FollowJointTrajectory
from ocm_interfaces.msg import ArmState, ObjectDetections
from ocm_interfaces.srv import ResetWorld, RunSkill, SetSuction
from ocm_ros.action_server import KeptResultsActionServer
from ocm_ros.msg_conversions import arrays_to_pose, scene_to_msg
from ocm_ros.node_config import (
    declare_config,
    error_response,
    guarded,
    serialisation_error,
)
from ocm_ros.node_runtime import (
    CallbackTracker,
    finish_goal,
    GoalCancel,
    log_failure,
    reset_seed,
    run_node,
    STOP_TIMEOUT_S,
)
from ocm_ros.qos import LATCHED_STATE_QOS, SENSOR_DATA_QOS
from ocm_sim import motion
from ocm_sim import ur5_description as ur5
from ocm_sim.abstract_world import AbstractWorld
from ocm_sim.world import World

Trajectory = FollowJointTrajectory

#: Most waypoints in one trajectory goal (the skills send a few hundred).
MAX_WAYPOINTS = 10_000
#: Longest trajectory (s of sim time) a goal may ask for.
MAX_TRAJECTORY_S = 600.0
#: Most joint names a goal may carry before it is refused unread.
MAX_JOINT_NAMES = 64
#: A segment may ask for this much more than the URDF's velocity limit (rounding of the
#: sender's timing) before the goal is refused.
VELOCITY_LIMIT_SLACK = 1.05
#: A first waypoint at t = 0 must lie this close to the current angles (rad), as a joint
#: trajectory controller's start tolerance: the arm cannot jump.
START_TOLERANCE_RAD = 0.05

#: The settling of `ocm_skills.sim_arm.SimArm` (the same default rule), so that motion over
#: the graph ends as the in-process physics backend's does: after the last waypoint the
#: arm holds the final angles until within the tolerance and nearly still, or
#: GOAL_TOLERANCE_VIOLATED.
SETTLE = motion.SettleRule()
#: Contacts closer than this (m, PyBullet's contact distance; negative = penetration)
#: count as touching for a guarded move. The manifold also lists points a few mm apart.
CONTACT_DISTANCE_M = 5e-4
#: Sim seconds the objects settle in a reset (World.reset's default).
RESET_SETTLE_S = 0.1
#: Sim seconds between two feedback messages of a running trajectory.
FEEDBACK_PERIOD_S = 0.05

#: Wrapping counters: seq and commands_done are uint64 (``episode`` wraps at
#: ocm_core.limits.EPISODE_MODULUS).
COUNTER_MODULUS = 2**64
#: Seconds a finished goal's result stays available (see the skill server).
RESULT_TIMEOUT_S = 2.0
#: Wall seconds a publisher waits for a world read before it sends the last one again.
READ_TIMEOUT_S = 0.5

#: visualization_msgs Marker types of the object shapes (a holed cube shows as its box).
MARKER_SHAPES = {'cube': 1, 'cylinder': 3, 'holed_cube': 1}
#: After a command the markers go out again only if an object moved more than this
#: (m, or quaternion component): building them is 0.4 ms, most commands move the arm
#: alone, and RViz keeps the latched ones.
MARKER_MOVE_TOLERANCE = 1e-4
#: Worlds of the ``backend`` parameter.
SIM_BACKENDS = ('physics', 'abstract')


@dataclass
class SimNodeConfig:
    """Parameters of the sim node (all but real_time_factor are read at start)."""

    task: str = doc_field('b', 'Task whose objects populate the world (a..d or a file).',
                          read_only=True)
    backend: str = doc_field(
        'physics', "World: 'physics' (the PyBullet UR5, trajectory and suction interfaces) "
        "or 'abstract' (the abstract model's transitions, served as ocm/sim/run_skill).",
        choices=SIM_BACKENDS, read_only=True)
    seed: int = doc_field(0, 'Seed of the initial object placement.', low=0, high=MAX_SEED,
                          read_only=True)
    detection_rate_hz: float = doc_field(
        15.0, 'Rate (Hz, wall clock) of the detections, the arm state and /clock.',
        low=0.5, high=200.0, read_only=True)
    publish_clock: bool = doc_field(True, 'Publish the sim time on /clock (this node is the '
                                    'time source; physics world only: the abstract model '
                                    'has no time).', read_only=True)
    publish_images: bool = doc_field(False, 'Render and publish the Kinect2 RGB and depth '
                                     'images with their CameraInfo.', read_only=True)
    image_rate_hz: float = doc_field(2.0, 'Rate (Hz, wall clock) of the camera images.',
                                     low=0.1, high=30.0, read_only=True)
    image_scale: float = doc_field(0.25, 'Image size as a fraction of the Kinect2 colour '
                                   'camera (1920 x 1080), same field of view.', low=0.05,
                                   high=1.0, read_only=True)
    real_time_factor: float = doc_field(
        0.0, 'Pace the physics to the wall clock while a command runs: 1 = real time, '
        '0 = as fast as the CPU allows (applies from the next command).', low=0.0, high=100.0)
    vacuum_settle_s: float = doc_field(
        0.0, 'Sim seconds stepped after a suction switch before the vacuum switch is read '
        '(the suction cup seals at once on a face it presses).', low=0.0, high=5.0,
        read_only=True)
    result_timeout_s: float = doc_field(
        RESULT_TIMEOUT_S, 'Seconds a finished goal keeps its result for a late client.',
        low=1.0, high=900.0, read_only=True)


def to_time_msg(seconds: float):
    """builtin_interfaces/Time of ``seconds`` >= 0."""
    from builtin_interfaces.msg import Time

    nanoseconds = int(round(seconds * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


@dataclass(frozen=True)
class WorldSnapshot:
    """The world as read at one instant (under the world lock)."""

    sim_time: float
    episode: int
    commands_done: int
    positions: np.ndarray  # (N, 3) object centres, base frame
    quaternions: np.ndarray  # (N, 4) wxyz
    joints: np.ndarray  # (6,) rad, ur5.ARM_JOINT_NAMES order
    ee_position: np.ndarray  # (3,)
    ee_quaternion: np.ndarray  # (4,) wxyz
    suction_on: bool
    held_object_id: str | None
    read_no: int = 0  # reads of the world before this one: orders the snapshots

    def older_than(self, other: 'WorldSnapshot | None') -> bool:
        """Whether ``other`` is a later reading of the world. The detection tick and a
        command's end both publish readings: none that is older than one already sent
        goes out, or commands_done would run backwards."""
        return other is not None and self.read_no < other.read_no


class WorldClosedError(RuntimeError):
    """The world was closed (the node is stopping)."""


class WorldJobs:
    """Run short reads (or renders) on the world from any thread, without starving.

    A thread that wants the world queues a job. If the world lock is free it runs the
    queue itself; while a command holds the lock, the command's thread runs the queue
    after its next physics step (`run_pending`).
    """

    def __init__(self, lock: threading.Lock) -> None:
        self.lock = lock
        self._queue: list = []
        self._queue_lock = threading.Lock()

    def run_pending(self) -> None:
        """Run the queued jobs; the caller holds the world lock."""
        if not self._queue:  # no lock needed for a peek: a late job is seen next step
            return
        with self._queue_lock:
            jobs, self._queue = self._queue, []
        for job in jobs:
            job()

    def call(self, fn, timeout_s: float = READ_TIMEOUT_S):
        """``fn()`` run under the world lock; raises TimeoutError when nobody ran it."""
        done = threading.Event()
        box: dict = {}

        def job() -> None:
            try:
                box['value'] = fn()
            except BaseException as err:  # noqa: BLE001 - handed to the caller
                box['error'] = err
            done.set()

        with self._queue_lock:
            self._queue.append(job)
        deadline = time.monotonic() + timeout_s
        while not done.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                with self._queue_lock:
                    if job in self._queue:
                        self._queue.remove(job)
                if done.is_set():
                    break
                raise TimeoutError('the world did not answer in time')
            if self.lock.acquire(timeout=min(remaining, 0.01)):
                try:
                    self.run_pending()
                finally:
                    self.lock.release()
            else:
                done.wait(0.001)
        if 'error' in box:
            raise box['error']
        return box['value']


def check_trajectory(goal, current: np.ndarray):
    """Validate a FollowJointTrajectory goal against the UR5.

    Returns ``(error_code, message, times (K,), positions (K, 6) in ARM_JOINT_NAMES
    order)``; error_code is SUCCESSFUL when the goal can run, else INVALID_GOAL (shapes,
    sizes, numbers, times) or INVALID_JOINTS (names, joint or velocity limits).
    """
    names = list(goal.joint_names)
    expected = list(ur5.ARM_JOINT_NAMES)
    n_joints = len(expected)
    if len(names) > MAX_JOINT_NAMES or sorted(names) != sorted(expected):
        shown = clip_text(names[:MAX_JOINT_NAMES], 200)
        return (Trajectory.Result.INVALID_JOINTS,
                f'joint_names must be the UR5 joints {expected} (each once, any order), got '
                f'{len(names)} names: {shown}', None, None)
    n_points = len(goal.time_from_start)
    n_values = len(goal.positions)
    if n_points < 1 or n_points > MAX_WAYPOINTS:
        return (Trajectory.Result.INVALID_GOAL,
                f'a trajectory needs 1 to {MAX_WAYPOINTS} waypoints, got {n_points} times',
                None, None)
    if n_values != n_points * n_joints:
        return (Trajectory.Result.INVALID_GOAL,
                f'positions must hold {n_joints} angles per waypoint: {n_points} times need '
                f'{n_points * n_joints} positions, got {n_values}', None, None)
    times = np.asarray(goal.time_from_start, dtype=float)
    values = np.asarray(goal.positions, dtype=float).reshape(n_points, n_joints)
    if not np.all(np.isfinite(times)):
        return (Trajectory.Result.INVALID_GOAL,
                'time_from_start contains NaN or inf', None, None)
    if not np.all(np.isfinite(values)):
        k = int(np.argwhere(~np.isfinite(values))[0][0])
        return (Trajectory.Result.INVALID_GOAL,
                f'positions of waypoint {k} contain NaN or inf', None, None)
    if times[0] < 0.0 or np.any(np.diff(times) <= 0.0):
        return (Trajectory.Result.INVALID_GOAL,
                'time_from_start must start at 0 s or later and increase strictly', None, None)
    if times[-1] > MAX_TRAJECTORY_S:
        return (Trajectory.Result.INVALID_GOAL,
                f'the trajectory lasts {times[-1]:g} s; the limit is {MAX_TRAJECTORY_S:g} s',
                None, None)
    order = [names.index(name) for name in expected]
    positions = values[:, order]
    low, high = ur5.JOINT_LOWER_LIMITS, ur5.JOINT_UPPER_LIMITS
    outside = (positions < low) | (positions > high)
    if np.any(outside):
        k, j = (int(v) for v in np.argwhere(outside)[0])
        return (Trajectory.Result.INVALID_JOINTS,
                f'waypoint {k}: {expected[j]} = {positions[k, j]:g} rad lies outside its '
                f'limits [{low[j]:g}, {high[j]:g}]', None, None)
    if times[0] == 0.0 and np.max(np.abs(positions[0] - current)) > START_TOLERANCE_RAD:
        return (Trajectory.Result.INVALID_GOAL,
                f'the first waypoint is at t = 0 but {np.max(np.abs(positions[0] - current)):.3f}'
                f' rad from the current angles (start tolerance {START_TOLERANCE_RAD} rad): '
                'give it a later time', None, None)
    # Segment speeds, the first one from the current angles.
    full_t = np.concatenate([[0.0], times]) if times[0] > 0.0 else times
    full_q = np.vstack([current, positions]) if times[0] > 0.0 else positions
    if len(full_t) > 1:
        speeds = np.abs(np.diff(full_q, axis=0)) / np.diff(full_t)[:, None]
        ratio = speeds / ur5.JOINT_VELOCITY_LIMITS
        if np.max(ratio) > VELOCITY_LIMIT_SLACK:
            k, j = (int(v) for v in np.unravel_index(np.argmax(ratio), ratio.shape))
            return (Trajectory.Result.INVALID_JOINTS,
                    f'segment {k} asks {expected[j]} for {speeds[k, j]:.3g} rad/s; its limit is '
                    f'{ur5.JOINT_VELOCITY_LIMITS[j]:g} rad/s', None, None)
    return Trajectory.Result.SUCCESSFUL, '', full_t, full_q


class LinearTrajectory:
    """Waypoints interpolated linearly in joint space; velocity = the segment's slope."""

    def __init__(self, times: np.ndarray, positions: np.ndarray) -> None:
        self.times = times  # (K,), times[0] == 0 or a single point
        self.positions = positions  # (K, 6)

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (6,) at time ``t`` (clamped at the ends)."""
        if len(self.times) == 1 or t >= self.times[-1]:
            return self.positions[-1].copy(), np.zeros(self.positions.shape[1])
        if t <= self.times[0]:
            return self.positions[0].copy(), np.zeros(self.positions.shape[1])
        k = int(np.searchsorted(self.times, t, side='right')) - 1
        span = self.times[k + 1] - self.times[k]
        a = (t - self.times[k]) / span
        slope = (self.positions[k + 1] - self.positions[k]) / span
        return (1.0 - a) * self.positions[k] + a * self.positions[k + 1], slope


class SimNode(Node):
    """The PyBullet world as a ROS node: camera, arm driver, reset.

    ``node_kwargs`` go to ``rclpy.node.Node`` (``context``, ``parameter_overrides``, ...).
    """

    def __init__(self, **node_kwargs) -> None:
        super().__init__('sim_node', **node_kwargs)
        self.config = declare_config(self, SimNodeConfig)
        self.task = load_task(self.config.task)
        self.physics = self.config.backend == 'physics'
        if self.config.publish_images and not self.physics:
            raise ValueError('parameter publish_images needs backend physics: the abstract '
                             'world has nothing to render')
        self.world = World(self.task) if self.physics else AbstractWorld(self.task)
        self._reset_settle_s = RESET_SETTLE_S if self.physics else 0.0
        self.world_id = uuid.uuid4().hex  # new at every start: names this world
        self.object_ids = self.world.object_ids
        self._specs = {o.id: o for o in self.task.all_objects}
        self._camera_from_base = frames.invert(frames.kinect_in_base())
        self._arm_lock = threading.Lock()  # one command at a time on the arm
        self._world_lock = threading.Lock()  # every PyBullet call
        self._jobs = WorldJobs(self._world_lock)
        self._stopping = threading.Event()
        self._closed = False
        self._callbacks = CallbackTracker()  # idle, wait_idle
        self._episode = 0
        self._commands_done = 0
        self._clock_base = 0.0  # sim time simulated before the last reset
        self._seed = int(self.config.seed)
        self._detection_seq = 0
        self._arm_seq = 0
        self._reads = 0  # world reads (WorldSnapshot.read_no), under the world lock
        self._publish_lock = threading.Lock()  # the state publishers and their seq counters
        self._state_shown: WorldSnapshot | None = None  # the reading last published
        self._markers_lock = threading.Lock()  # the markers publisher, `_markers_shown`
        self._markers_shown: WorldSnapshot | None = None  # the reading the markers show
        self._camera = None
        if self.config.publish_images:
            from ocm_sim.camera import overhead_kinect

            self._camera = overhead_kinect(self.config.image_scale)

        # Commands that step the physics or reset the world (long) run in the thread pool;
        # the action server's own requests, the parameter services and the abstract
        # world's transitions (quick) run in the spin thread (`quick_callback`).
        group = ReentrantCallbackGroup()
        self.quick_callbacks = ReentrantCallbackGroup()
        self.detections_pub = self.create_publisher(ObjectDetections, 'ocm/camera/detections',
                                                    SENSOR_DATA_QOS)
        self.arm_state_pub = self.create_publisher(ArmState, 'ocm/arm/state', SENSOR_DATA_QOS)
        self.markers_pub = self._create_markers_publisher()
        self.clock_pub = None
        if self.config.publish_clock and self.physics:  # the abstract model has no time
            from rosgraph_msgs.msg import Clock as ClockMsg

            self.clock_pub = self.create_publisher(ClockMsg, '/clock', SENSOR_DATA_QOS)
        self.action_server = None
        if self.physics:
            self.action_server = KeptResultsActionServer(
                self, FollowJointTrajectory, 'ocm/arm/follow_joint_trajectory',
                execute_callback=self._execute, goal_callback=self._on_goal,
                cancel_callback=self._on_cancel, callback_group=self.quick_callbacks,
                result_timeout=float(self.config.result_timeout_s))
            self.create_service(SetSuction, 'ocm/arm/set_suction', self._on_set_suction,
                                callback_group=group)
        else:
            self.create_service(RunSkill, 'ocm/sim/run_skill', self._on_run_skill,
                                callback_group=self.quick_callbacks)
        self.create_service(ResetWorld, 'ocm/sim/reset_world', self._on_reset_world,
                            callback_group=group)
        with self._arm_lock, self._world_lock:
            self.world.reset(seed=self._seed, settle_time=self._reset_settle_s)
            self._latest = self._read_world()
        self._publish_markers(self._latest)
        # Wall-clock timers on the steady clock: the sim time stands still between
        # commands, and a timer on it would stop the camera with the world.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0 / self.config.detection_rate_hz, self._on_detection_tick,
                          callback_group=MutuallyExclusiveCallbackGroup(), clock=steady)
        if self._camera is not None:
            self._image_pubs = self._create_image_publishers()
            self.create_timer(1.0 / self.config.image_rate_hz, self._on_image_tick,
                              callback_group=MutuallyExclusiveCallbackGroup(), clock=steady)
        self.get_logger().info(f'sim node ready: task {self.task.name}, '
                               f'{self.config.backend} world, seed {self._seed}, '
                               f'world {self.world_id}')

    # -- world --------------------------------------------------------------------------
    def sim_time(self) -> float:
        """Sim seconds since the node started (never goes back); world lock held."""
        return self._clock_base + self.world.sim_time

    def _read_world(self) -> WorldSnapshot:
        """Read the world; the caller holds the world lock."""
        if self._closed:
            raise WorldClosedError('the world is closed')
        w = self.world
        poses = w.object_poses()
        ee_position, ee_quaternion = w.tcp_pose()
        self._reads += 1
        return WorldSnapshot(
            sim_time=self.sim_time(), episode=self._episode,
            commands_done=self._commands_done,
            positions=np.array([poses[i][0] for i in self.object_ids]).reshape(-1, 3),
            quaternions=np.array([poses[i][1] for i in self.object_ids]).reshape(-1, 4),
            joints=w.joint_positions(), ee_position=ee_position, ee_quaternion=ee_quaternion,
            suction_on=w.suction_on, held_object_id=w.held_object_id,
            read_no=self._reads)

    def _step(self) -> None:
        """One physics step under the world lock, then serve queued reads."""
        with self._world_lock:
            self.world.step(1)
            self._jobs.run_pending()

    def _touching(self) -> bool:
        """True when the suction cup or the held object touches anything (world lock)."""
        w = self.world
        c = w.client
        for point in pb.getContactPoints(bodyA=w.robot, linkIndexA=w.cup_link,
                                         physicsClientId=c):
            if point[2] != w.robot and point[8] <= CONTACT_DISTANCE_M:
                return True
        held = w.gripper.held_body
        if held is not None:
            for point in pb.getContactPoints(bodyA=held, physicsClientId=c):
                if point[2] != w.robot and point[8] <= CONTACT_DISTANCE_M:
                    return True
        return False

    def _command_done(self, command=None) -> WorldSnapshot:
        """Count a finished arm command and publish the world after it: at once, not at
        the next tick (a client waits in lockstep for the state of this command).

        ``command()``, when given, is the command itself, run in the same hold of the world
        lock as its count and the reading: a detection tick in between would show the new
        world under the old count (the abstract world's transitions)."""
        with self._world_lock:
            if command is not None:
                command()
            self._commands_done = (self._commands_done + 1) % COUNTER_MODULUS
            self._latest = snapshot = self._read_world()
        self._publish_state(snapshot)
        self._publish_markers(snapshot, only_if_moved=True)
        return snapshot

    # -- publishers ---------------------------------------------------------------------
    def _create_markers_publisher(self):
        from visualization_msgs.msg import MarkerArray

        return self.create_publisher(MarkerArray, 'ocm/sim/markers', LATCHED_STATE_QOS)

    def _create_image_publishers(self):
        from sensor_msgs.msg import CameraInfo, Image

        return (self.create_publisher(Image, 'ocm/camera/rgb/image_raw', SENSOR_DATA_QOS),
                self.create_publisher(Image, 'ocm/camera/depth/image_raw', SENSOR_DATA_QOS),
                self.create_publisher(CameraInfo, 'ocm/camera/rgb/camera_info',
                                      SENSOR_DATA_QOS))

    def _safe_publish(self, publisher, msg) -> None:
        # On Ctrl-C the context goes down while a tick or a command may still finish.
        if not self.context.ok():
            return
        try:
            publisher.publish(msg)
        except Exception:  # noqa: BLE001 - the context may go down meanwhile
            if self.context.ok():
                raise

    def _publish_markers(self, snapshot: WorldSnapshot, only_if_moved: bool = False) -> None:
        """Publish the objects as markers, unless a later reading went out already or,
        ``only_if_moved``, no object moved since the last markers
        (`MARKER_MOVE_TOLERANCE`)."""
        with self._markers_lock:
            shown = self._markers_shown
            if snapshot.older_than(shown):
                return
            if (only_if_moved and shown is not None and shown.episode == snapshot.episode
                    and np.allclose(shown.positions, snapshot.positions, rtol=0.0,
                                    atol=MARKER_MOVE_TOLERANCE)
                    and np.allclose(shown.quaternions, snapshot.quaternions, rtol=0.0,
                                    atol=MARKER_MOVE_TOLERANCE)):
                return
            self._markers_shown = snapshot
            self._publish_markers_locked(snapshot)

    def _publish_markers_locked(self, snapshot: WorldSnapshot) -> None:
        from visualization_msgs.msg import Marker, MarkerArray

        markers = MarkerArray()
        stamp = to_time_msg(snapshot.sim_time)
        for k, object_id in enumerate(self.object_ids):
            spec = self._specs[object_id]
            marker = Marker()
            marker.header.frame_id = frames.BASE_FRAME
            marker.header.stamp = stamp
            marker.ns = 'ocm_objects'
            marker.id = k
            marker.type = MARKER_SHAPES.get(spec.shape, Marker.CUBE)
            marker.action = Marker.ADD
            marker.pose = arrays_to_pose(snapshot.positions[k], snapshot.quaternions[k])
            marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in spec.size)
            (marker.color.r, marker.color.g, marker.color.b,
             marker.color.a) = (float(v) for v in spec.rgba)
            marker.text = object_id
            markers.markers.append(marker)
        self._safe_publish(self.markers_pub, markers)

    def _on_detection_tick(self) -> None:
        with self._callbacks.tracked():
            if self._stopping.is_set() or self._closed:
                return
            try:
                snapshot = self._jobs.call(self._read_world)
                with self._publish_lock:  # a command's end may have read a newer one
                    if self._latest is None or self._latest.older_than(snapshot):
                        self._latest = snapshot
            except TimeoutError:
                snapshot = self._latest  # a render holds the world: send the last reading
            except WorldClosedError:
                return
            self._publish_state(snapshot)

    def _publish_state(self, snapshot: WorldSnapshot) -> None:
        """Publish the detections, the arm state and /clock of ``snapshot``, unless a
        later reading went out already (`WorldSnapshot.older_than`)."""
        with self._publish_lock:
            if snapshot.older_than(self._state_shown):
                return
            self._state_shown = snapshot
            self._publish_state_locked(snapshot)

    def _publish_state_locked(self, snapshot: WorldSnapshot) -> None:
        stamp = to_time_msg(snapshot.sim_time)
        detections = ObjectDetections()
        detections.header.stamp = stamp
        detections.header.frame_id = frames.CAMERA_FRAME
        detections.seq = self._detection_seq
        self._detection_seq = (self._detection_seq + 1) % COUNTER_MODULUS
        detections.world_id = self.world_id
        detections.episode = snapshot.episode
        detections.commands_done = snapshot.commands_done
        positions, quaternions = frames.transform_poses(
            self._camera_from_base, snapshot.positions, snapshot.quaternions)
        detections.ids = list(self.object_ids)
        detections.poses = [arrays_to_pose(p, q) for p, q in zip(positions, quaternions)]
        self._safe_publish(self.detections_pub, detections)

        arm = ArmState()
        arm.header.stamp = stamp
        arm.header.frame_id = frames.BASE_FRAME
        arm.seq = self._arm_seq
        self._arm_seq = (self._arm_seq + 1) % COUNTER_MODULUS
        arm.world_id = self.world_id
        arm.episode = snapshot.episode
        arm.commands_done = snapshot.commands_done
        if len(snapshot.joints):  # the abstract world has no joints
            arm.joint_names = list(ur5.ARM_JOINT_NAMES)
            arm.joint_positions = [float(v) for v in snapshot.joints]
        arm.ee_pose = arrays_to_pose(snapshot.ee_position, snapshot.ee_quaternion)
        arm.suction_on = snapshot.suction_on
        arm.vacuum_seal = snapshot.held_object_id is not None
        self._safe_publish(self.arm_state_pub, arm)

        if self.clock_pub is not None:
            from rosgraph_msgs.msg import Clock as ClockMsg

            self._safe_publish(self.clock_pub, ClockMsg(clock=stamp))

    def _on_image_tick(self) -> None:
        with self._callbacks.tracked():
            if self._stopping.is_set() or self._closed:
                return

            def render():
                if self._closed:
                    raise WorldClosedError('the world is closed')
                return self._camera.render(self.world.client), self.sim_time()

            try:
                frame, sim_time = self._jobs.call(render, timeout_s=5.0)
            except (TimeoutError, WorldClosedError):
                return
            self._publish_images(frame, sim_time)

    def _publish_images(self, frame, sim_time: float) -> None:
        from sensor_msgs.msg import CameraInfo, Image

        rgb_pub, depth_pub, info_pub = self._image_pubs
        k = frame.intrinsics
        stamp = to_time_msg(sim_time)
        rgb = Image()
        rgb.header.stamp, rgb.header.frame_id = stamp, frames.CAMERA_FRAME
        rgb.height, rgb.width, rgb.encoding = k.height, k.width, 'rgb8'
        rgb.step = 3 * k.width
        rgb.data = np.ascontiguousarray(frame.rgb, dtype=np.uint8).tobytes()
        depth = Image()
        depth.header.stamp, depth.header.frame_id = stamp, frames.CAMERA_FRAME
        depth.height, depth.width, depth.encoding = k.height, k.width, '32FC1'
        depth.is_bigendian = sys.byteorder == 'big'
        depth.step = 4 * k.width
        depth.data = np.ascontiguousarray(frame.depth, dtype=np.float32).tobytes()
        info = CameraInfo()
        info.header.stamp, info.header.frame_id = stamp, frames.CAMERA_FRAME
        info.height, info.width = k.height, k.width
        info.distortion_model = 'plumb_bob'
        info.d = [0.0] * 5
        info.k = [float(v) for v in k.matrix().ravel()]
        info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        info.p = [k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        self._safe_publish(rgb_pub, rgb)
        self._safe_publish(depth_pub, depth)
        self._safe_publish(info_pub, info)

    # -- helpers ------------------------------------------------------------------------
    def _scene_msg(self, snapshot: WorldSnapshot):
        """The ground-truth SceneState (base frame) of a snapshot."""
        held = (None if snapshot.held_object_id is None
                else self.object_ids.index(snapshot.held_object_id))
        scene = self.task.make_scene(snapshot.positions, snapshot.quaternions,
                                     snapshot.ee_position, snapshot.ee_quaternion,
                                     snapshot.suction_on, held)
        return scene_to_msg(scene, {i: s.shape for i, s in self._specs.items()},
                            {i: s.color for i, s in self._specs.items()}, frames.BASE_FRAME,
                            to_time_msg(snapshot.sim_time), episode=snapshot.episode,
                            world_id=self.world_id, commands_done=snapshot.commands_done)

    # -- action -------------------------------------------------------------------------
    def _on_goal(self, _goal_request) -> GoalResponse:
        # Accept every goal: the execute callback answers a bad or busy one with a result
        # that says why, which a bare rejection could not carry.
        return GoalResponse.ACCEPT

    def _on_cancel(self, _goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    def _execute(self, goal_handle):
        with self._callbacks.tracked():
            try:
                result = self._execute_goal(goal_handle)
            except Exception as err:  # noqa: BLE001 - answered as an error, keep serving
                log_failure(self, 'follow_joint_trajectory', err)
                result = error_response(Trajectory.Result(), Trajectory.Result.INVALID_GOAL,
                                        f'internal error: {type(err).__name__}: '
                                        f'{clip_text(err, 200)}')
            reason = serialisation_error(result)
            if reason is not None:
                result = error_response(Trajectory.Result(), Trajectory.Result.INVALID_GOAL,
                                        'internal error: result not sendable')
            finish_goal(self, goal_handle, result, Trajectory.Result.CANCELED,
                        'follow_joint_trajectory', self._stopping)
            return result

    def _execute_goal(self, goal_handle):
        goal = goal_handle.request
        result = Trajectory.Result()
        if not self._arm_lock.acquire(blocking=False):
            return error_response(result, Trajectory.Result.BUSY,
                                  'the arm is busy with another command; try again later')
        try:
            cancel = GoalCancel(self._stopping, goal_handle)
            if self._stopping.is_set() or self._closed:
                return error_response(result, Trajectory.Result.CANCELED,
                                      'the sim node is shutting down')
            with self._world_lock:
                current = self.world.joint_positions()
            code, message, times, positions = check_trajectory(goal, current)
            if code != Trajectory.Result.SUCCESSFUL:
                self.get_logger().warning(f'trajectory refused: {message}')
                return error_response(result, code, message)
            if cancel.is_set:
                return error_response(result, Trajectory.Result.CANCELED,
                                      'canceled before it started')
            code, message, duration = self._follow(LinearTrajectory(times, positions),
                                                   bool(goal.stop_on_contact), cancel,
                                                   goal_handle)
            snapshot = self._command_done()
        finally:
            self._arm_lock.release()
        result.success = code in (Trajectory.Result.SUCCESSFUL,
                                  Trajectory.Result.STOPPED_ON_CONTACT)
        result.error_code = code
        result.error_msg = message
        result.final_positions = [float(v) for v in snapshot.joints]
        result.duration = float(duration)
        self._feedback(goal_handle, 1.0 if result.success else None, snapshot.joints)
        return result

    def _feedback(self, goal_handle, progress, joints) -> None:
        if progress is None or not self.context.ok():
            return
        try:
            goal_handle.publish_feedback(Trajectory.Feedback(
                progress=float(min(1.0, max(0.0, progress))),
                joint_positions=[float(v) for v in joints]))
        except Exception:  # noqa: BLE001 - a lost feedback never fails the motion
            pass

    def _follow(self, trajectory: LinearTrajectory, stop_on_contact: bool, cancel,
                goal_handle) -> tuple[int, str, float]:
        """Run the trajectory on the sim's joint controller (`ocm_sim.motion.follow`, as
        `ocm_skills.sim_arm.SimArm` does). Returns (code, message, sim seconds); the
        caller holds the arm lock."""
        w = self.world
        w.real_time_factor = float(self.config.real_time_factor)
        next_feedback = [0.0]

        def after_step(elapsed: float) -> bool:  # under the world lock
            touching = stop_on_contact and self._touching()
            self._jobs.run_pending()
            if not touching and elapsed >= next_feedback[0] and elapsed <= trajectory.duration:
                next_feedback[0] = elapsed + FEEDBACK_PERIOD_S
                self._feedback(goal_handle, elapsed / max(trajectory.duration, w.time_step),
                               w.joint_positions())
            return touching

        result = motion.follow(
            w, trajectory.sample, trajectory.duration, trajectory.positions[-1],
            gain=motion.POSITION_GAIN, settle=SETTLE, cancel=cancel, after_step=after_step,
            lock=self._world_lock)
        elapsed = result.duration
        if result.end is motion.MotionEnd.DONE:
            return Trajectory.Result.SUCCESSFUL, '', elapsed
        if result.end is motion.MotionEnd.STOPPED:
            return (Trajectory.Result.STOPPED_ON_CONTACT,
                    f'stopped on contact after {elapsed:.3f} s', elapsed)
        if result.end is motion.MotionEnd.CANCELED:
            return Trajectory.Result.CANCELED, 'canceled', elapsed
        return (Trajectory.Result.GOAL_TOLERANCE_VIOLATED,
                f'the arm did not settle at the last waypoint within {SETTLE.timeout:g} s '
                f'(error {result.error:.4f} rad)', elapsed)

    def _hold(self) -> None:
        with self._world_lock:
            motion.hold(self.world)

    # -- services -----------------------------------------------------------------------
    def _on_set_suction(self, request, response):
        with self._callbacks.tracked():
            return self._set_suction(request, response)

    @guarded(SetSuction.Response.FAILED)
    def _set_suction(self, request, response):
        if not self._arm_lock.acquire(blocking=False):
            return error_response(response, SetSuction.Response.BUSY,
                                  'the arm is busy with another command; try again later')
        try:
            if self._stopping.is_set() or self._closed:
                return error_response(response, SetSuction.Response.FAILED,
                                      'the sim node is shutting down')
            w = self.world
            w.real_time_factor = float(self.config.real_time_factor)
            with self._world_lock:
                w.gripper.set_vacuum(bool(request.on))
            for _ in range(int(round(self.config.vacuum_settle_s / w.time_step))):
                self._step()
            snapshot = self._command_done()
        finally:
            self._arm_lock.release()
        response.success = True
        response.vacuum_seal = snapshot.held_object_id is not None
        return response

    def _on_run_skill(self, request, response):
        with self._callbacks.tracked():
            return self._run_skill(request, response)

    @guarded(int(Outcome.INTERNAL_ERROR))
    def _run_skill(self, request, response):
        """Abstract world: one transition of the model; the scene after it."""
        if not self._arm_lock.acquire(blocking=False):
            return error_response(response, int(Outcome.BUSY),
                                  'the arm is busy with another command; try again later')
        try:
            if self._stopping.is_set() or self._closed:
                return error_response(response, int(Outcome.INTERNAL_ERROR),
                                      'the sim node is shutting down')
            results = []
            snapshot = self._command_done(lambda: results.append(self.world.run_skill(
                request.skill, request.object_id, float(request.timeout_s) or None)))
            result = results[0]
        finally:
            self._arm_lock.release()
        response.success = result.outcome == Outcome.SUCCESS
        response.error_code = int(result.outcome)
        response.error_msg = clip_message(result.message)
        response.duration_s = float(result.duration)
        response.scene = self._scene_msg(snapshot)
        return response

    def _on_reset_world(self, request, response):
        with self._callbacks.tracked():
            return self._reset_world(request, response)

    @guarded(ResetWorld.Response.FAILED)
    def _reset_world(self, request, response):
        new_seed, reason = reset_seed(int(request.seed), self._seed)
        if new_seed is None:
            return error_response(response, ResetWorld.Response.FAILED, reason)
        if not self._arm_lock.acquire(blocking=False):
            return error_response(response, ResetWorld.Response.BUSY,
                                  'the arm is busy with another command; try again later')
        try:
            # Under the arm lock: -1 means the seed after the last reset, and a reset that
            # finished meanwhile may have changed it since the check above.
            new_seed, _reason = reset_seed(int(request.seed), self._seed)
            if self._stopping.is_set() or self._closed:
                return error_response(response, ResetWorld.Response.FAILED,
                                      'the sim node is shutting down')
            with self._world_lock:
                # The settling inside reset is sim time too: the clock never goes back.
                self._clock_base += self.world.sim_time
                self.world.real_time_factor = 0.0  # a reset is not watched
                self.world.reset(seed=new_seed, settle_time=self._reset_settle_s)
                self._clock_base += self._reset_settle_s
                self._seed = new_seed
                self._episode = (self._episode + 1) % EPISODE_MODULUS
                self._latest = snapshot = self._read_world()
        finally:
            self._arm_lock.release()
        self._publish_state(snapshot)
        self._publish_markers(snapshot)
        response.success = True
        response.seed = new_seed  # not self._seed: another reset may have run since
        response.scene = self._scene_msg(snapshot)
        return response

    # -- shutdown -----------------------------------------------------------------------
    def request_stop(self) -> None:
        """Start no new command and cancel the running one (at its next step)."""
        self._stopping.set()

    @property
    def idle(self) -> bool:
        """True when none of this node's callbacks runs."""
        return self._callbacks.idle

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Cancel the running command, then close the world under both locks."""
        self._stopping.set()
        if not self._arm_lock.acquire(timeout=timeout_s):
            print('sim_node: a command did not stop in time; the world stays open',
                  file=sys.stderr)
            return False
        try:
            with self._world_lock:
                if not self._closed:
                    self._closed = True
                    self.world.close()
        finally:
            self._arm_lock.release()
        return True

    def wait_idle(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Wait until no callback of this node runs (see the skill server's)."""
        return self._callbacks.wait_idle(timeout_s)

    def quick_callback(self, entity) -> bool:
        """True for an entity whose callbacks never wait for long (``run_node``'s
        ``inline``: they run in the spin thread, no hand-off to the thread pool): the
        trajectory action's goal, cancel and result requests (its execute callback is a
        task and goes to the pool), the abstract world's transitions and the parameter
        services. Motion, suction, resets and the camera ticks stay in the pool."""
        group = entity.callback_group
        return group is self.quick_callbacks or group is self.default_callback_group

    def destroy_node(self) -> None:
        self.stop()
        self.wait_idle()
        if self.action_server is not None:
            self.action_server.destroy()
        super().destroy_node()


def main(args=None) -> None:
    run_node(SimNode, 'sim_node', args, num_threads=4, inline=lambda node: node.quick_callback)


if __name__ == '__main__':
    main()
