"""`ArmInterface` over ROS: the skills drive the sim node's UR5 driver interfaces.

`RosArm` talks to what a UR5 driver offers (names relative to ``namespace``), here served
by ``ocm_sim.sim_node``:

- action ``ocm/arm/follow_joint_trajectory`` (ocm_interfaces/action/FollowJointTrajectory):
  every trajectory, with ``stop_on_contact`` for the guarded descents
  (`execute_guarded`), and `wait` as a hold trajectory (the same angles for that long);
- service ``ocm/arm/set_suction``: the vacuum valve;
- service ``ocm/sim/reset_world``: a new placement from a seed (`reset_world`);
- topic ``ocm/arm/state`` (ArmState, sensor QoS): joints, TCP pose, suction, vacuum switch;
- service ``ocm/sim/run_skill`` of a sim node with the abstract world (`run_transition`):
  one transition of the abstract model instead of motion.

Lockstep, never "the latest message, hopefully": the sim node counts completed arm
commands (``commands_done``). After a command that ran (a trajectory result with final
angles, a suction switch that succeeded) the arm waits for the ArmState of the same world
and episode whose ``commands_done`` is at least the count after that command, and all
state reads (`now`, `joint_positions`, `tcp_pose`, `gripper_on`, `grasp_detected`) come
from that one message until the next command. The world is at rest between commands, so
that message is the world after the command.

Robot time is the sim time of the ArmState stamps. A deadline cuts a trajectory that would
run past it (the result is TIMEOUT), and a motion that is seen past it (arm state stamps
during the motion) is canceled. A cancel flag cancels the goal.

A sim node that dies or hangs ends any wait with `ArmConnectionError` within
``heartbeat_timeout_s`` (no arm state and no feedback that long) or when its server leaves
the ROS graph, whichever comes first; one that restarted (another ``world_id``) too. The
clients live on a private node spun by its own executor thread, so a caller may wait
inside another node's callback without a deadlock.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import rclpy
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.node import Node

from ocm_core.backend import CancelFlag
from ocm_core.limits import clip_text
from ocm_interfaces.action import FollowJointTrajectory
from ocm_interfaces.msg import ArmState
from ocm_interfaces.srv import ResetWorld, RunSkill, SetSuction
from ocm_ros.client import (
    DiscoverySettle,
    EXECUTORS,
    LockedActionClient,
    RosCallError,
    ServerWatch,
    SpinThread,
    wait_future,
)
from ocm_ros.msg_conversions import pose_to_arrays
from ocm_ros.qos import SENSOR_DATA_QOS
from ocm_sim import ur5_description as ur5
from ocm_skills.arm_interface import ArmInterface, ExecutionResult, ExecutionStatus
from ocm_skills.trajectory import JointTrajectory

Trajectory = FollowJointTrajectory
#: The sim node's joint trajectory controller (relative name).
TRAJECTORY_ACTION = 'ocm/arm/follow_joint_trajectory'

#: Seconds without an arm state (or trajectory feedback) after which the sim node counts
#: as gone. The sim node publishes its arm state at >= 0.5 Hz (15 Hz by default).
HEARTBEAT_TIMEOUT_S = 3.0
#: Seconds a reset or a suction switch may take before it counts as failed.
SERVICE_TIMEOUT_S = 30.0
#: Seconds to wait for a server that is not (yet) in the graph.
SERVER_WAIT_S = 2.0
#: Seconds to wait for the very first arm state (discovery of the topic).
FIRST_STATE_TIMEOUT_S = 10.0
#: Shorter waits than this (s) are no command (less than a physics step of 1/240 s).
MIN_WAIT_S = 1e-3
#: Period (s) of the checks while a goal runs (cancel flag, deadline, heartbeat).
POLL_S = 0.01


class ArmConnectionError(RuntimeError):
    """The arm's driver (the sim node) is gone, restarted, or not answering."""


class ArmCommandError(RuntimeError):
    """The driver refused a command (busy, invalid goal): a fault, not a skill outcome."""


def _stamp_s(stamp) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


class RosArm(ArmInterface):
    """The UR5 of a sim node (or a driver with the same interfaces) as an `ArmInterface`.

    Args:
        context: rclpy context of the private node (the caller's node's); None creates
            and owns one (ROS_DOMAIN_ID from the environment).
        namespace: namespace of the private node, so that relative names resolve like
            the caller's.
        node_name: name of the private node.
        heartbeat_timeout_s: see the module docstring.

    Call `reset_world` first: until then there is no state to read.
    """

    def __init__(self, context: Context | None = None, namespace: str = '', *,
                 node_name: str = 'ros_arm', heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S,
                 service_timeout_s: float = SERVICE_TIMEOUT_S,
                 server_wait_s: float = SERVER_WAIT_S) -> None:
        self._own_context = context is None
        if context is None:
            context = Context()
            rclpy.init(context=context)
        self.context = context
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.service_timeout_s = float(service_timeout_s)
        self.server_wait_s = float(server_wait_s)
        self.node = Node(node_name, context=context, namespace=namespace or None,
                         start_parameter_services=False)
        self._group = ReentrantCallbackGroup()
        self._cond = threading.Condition()
        self._settle = DiscoverySettle()
        self._newest: ArmState | None = None  # newest arm state of any world
        self._heard_wall_s = time.monotonic()  # last arm state or feedback (wall)
        self.state: ArmState | None = None  # the lockstep state: world after the last command
        self._expected: tuple | None = None  # (world_id, episode, commands_done) to wait for
        self.node.create_subscription(ArmState, 'ocm/arm/state', self._on_state,
                                      SENSOR_DATA_QOS, callback_group=self._group)
        self._trajectory = LockedActionClient(self.node, Trajectory, TRAJECTORY_ACTION,
                                         callback_group=self._group)
        self._suction = self.node.create_client(SetSuction, 'ocm/arm/set_suction',
                                                callback_group=self._group)
        self._reset = self.node.create_client(ResetWorld, 'ocm/sim/reset_world',
                                              callback_group=self._group)
        self._transition = self.node.create_client(RunSkill, 'ocm/sim/run_skill',
                                                   callback_group=self._group)
        # rclpy's EventsExecutor (C++), not its MultiThreadedExecutor: under the sim node's
        # feedback and arm-state stream the latter re-yields every task its pool has not
        # started yet, on each spin, and resubmits it; its task list grew and the skill
        # server spent 8.1 CPU s of a 15 s bench run spinning (bench/bench_graph_physics.py,
        # docs/benchmarks.md). The EventsExecutor of rclpy 7.1 dies on a task that raises
        # (ros2/rclpy#1641): the callbacks here only record and notify, and
        # `LockedActionClient` keeps rclpy's own response handling from raising.
        self._executor = EXECUTORS['events'](context)
        self._executor.add_node(self.node)
        self._interrupted = threading.Event()
        self._closed = False
        self._spinner = SpinThread(self._executor, self.node, f'{node_name}_spin',
                                   poll_s=0.05)
        self._spinner.start()

    # -- plumbing -----------------------------------------------------------------------
    def _on_state(self, msg: ArmState) -> None:
        with self._cond:
            self._newest = msg
            # Only the world we talk to is a heartbeat: a sim node restarted under a
            # command (another world_id) must not keep the wait for its result alive.
            if self._expected is None or msg.world_id == self._expected[0]:
                self._heard_wall_s = time.monotonic()
            self._cond.notify_all()

    def _heard(self) -> None:
        with self._cond:
            self._heard_wall_s = time.monotonic()

    def _silence(self) -> str | None:
        """Why the sim node counts as gone (no arm state for too long), or None. Before
        the first arm state (discovery) only the graph and the timeouts judge."""
        with self._cond:
            if self._newest is None:
                return None
            silent = time.monotonic() - self._heard_wall_s
        if silent > self.heartbeat_timeout_s:
            return (f'no arm state from the sim node for {silent:.1f} s (limit '
                    f'{self.heartbeat_timeout_s:g} s)')
        return None

    def _watch(self, in_graph):
        """A `wait_future` gone-check: the server left the graph, or the arm is silent,
        or the owner stops (`interrupt`)."""
        graph = ServerWatch(in_graph)
        return lambda: self.stopping_reason() or graph() or self._silence()

    def stopping_reason(self) -> str | None:
        """Why waits end now (`interrupt` or `close` was called), or None."""
        if self._interrupted.is_set() or self._closed:
            return 'the arm interface is stopping'
        return None

    def interrupt(self) -> None:
        """End every wait at once with `ArmConnectionError` (the owner is stopping); a
        running trajectory is left to the driver's own cancel (the caller's flag)."""
        self._interrupted.set()
        with self._cond:
            self._cond.notify_all()

    def _check_open(self) -> None:
        reason = self.stopping_reason()
        if reason is not None or not self.context.ok():
            raise ArmConnectionError(reason or 'the ROS context is shut down')

    def _wait_for_server(self, ready, what: str) -> None:
        """Wait up to ``server_wait_s`` for a server to appear in the graph, then let
        discovery settle (`DiscoverySettle`, keyed by the ``ready`` method's client)."""
        deadline = time.monotonic() + self.server_wait_s

        def wait() -> bool:
            while not ready():
                self._check_open()
                if time.monotonic() > deadline:
                    return False
                time.sleep(0.02)
            return True

        if not self._settle.wait_ready(getattr(ready, '__self__', ready), ready, wait):
            raise ArmConnectionError(f'{what} is not available after '
                                     f'{self.server_wait_s:g} s (is the sim node up?)')

    def _require_state(self) -> ArmState:
        if self.state is None:
            raise ArmConnectionError('no arm state yet: reset the world first')
        return self.state

    def _check_world(self) -> None:
        """Before a command: the sim node that answers is the one of the lockstep state
        (a restarted one has another world, and the arm somewhere else)."""
        state = self._require_state()
        with self._cond:
            newest = self._newest
        if newest is not None and newest.world_id != state.world_id:
            raise ArmConnectionError(f'the sim node restarted (world '
                                     f'{clip_text(newest.world_id)}, expected '
                                     f'{clip_text(state.world_id)}); reset the world')

    def _sync(self, what: str, new_world: bool = False) -> ArmState:
        """Wait for the arm state that reflects ``self._expected`` and make it `state`.

        ``new_world``: right after a reset, whose world may be new to this subscription
        (a restarted sim node: discovery first); otherwise an arm state of another world
        means the sim node restarted under us.
        """
        world_id, episode, count = self._expected
        start = time.monotonic()
        with self._cond:
            self._heard_wall_s = max(self._heard_wall_s, start)
            while True:
                msg = self._newest
                seen = msg is not None and msg.world_id == world_id
                if seen and msg.episode == episode and msg.commands_done >= count:
                    self.state = msg
                    return msg
                if msg is not None and not seen and not new_world:
                    raise ArmConnectionError(
                        f'{what}: the sim node restarted (world {clip_text(msg.world_id)}, '
                        f'expected {clip_text(world_id)}); reset the world')
                silent = time.monotonic() - self._heard_wall_s
                limit = (self.heartbeat_timeout_s if seen
                         else max(self.heartbeat_timeout_s, FIRST_STATE_TIMEOUT_S))
                if silent > limit:
                    raise ArmConnectionError(
                        f'{what}: no arm state of command {count} (world {clip_text(world_id)}'
                        f', episode {episode}) within {silent:.1f} s: the sim node is not '
                        'answering')
                if self.stopping_reason():
                    raise ArmConnectionError(f'{what}: {self.stopping_reason()}')
                self._cond.wait(0.05)

    def _command_ran(self, what: str) -> ArmState:
        """One more completed command: wait for the state after it."""
        world_id, episode, count = self._expected
        self._expected = (world_id, episode, count + 1)
        return self._sync(what)

    def _call(self, client, request, what: str, heartbeat: bool = True):
        """Call a service of the sim node; ``heartbeat``: the arm state of the current
        world must keep coming meanwhile (not for a reset, which may meet a new world)."""
        self._check_open()
        self._wait_for_server(client.service_is_ready, f'{what}: service {client.srv_name}')
        self._heard()
        watch = self._watch(client.service_is_ready)
        if not heartbeat:
            graph = ServerWatch(client.service_is_ready)
            watch = lambda: self.stopping_reason() or graph()  # noqa: E731
        try:
            return wait_future(client.call_async(request), self.service_timeout_s, what, watch)
        except RosCallError as err:
            raise self._lost(client, str(err)) from err

    def _lost(self, client, message: str) -> ArmConnectionError:
        """The error of a call that lost the sim node on ``client``, which then counts as
        new at its next call (a restarted sim node must settle again)."""
        self._settle.forget(client)
        return ArmConnectionError(message)

    # -- world ----------------------------------------------------------------------------
    def reset_world(self, seed: int):
        """Reset the sim's world from ``seed``; returns the ResetWorld response (ground
        truth scene, whose ``commands_done`` starts the lockstep count). Raises
        `ArmConnectionError` when the sim node is missing or fails the reset."""
        response = self._call(self._reset, ResetWorld.Request(seed=int(seed)),
                              'reset_world', heartbeat=False)
        if not response.success:
            raise ArmConnectionError(f'the sim node refused the reset (code '
                                     f'{response.error_code}): {response.error_msg}')
        scene = response.scene
        self.state = None
        self._expected = (scene.world_id, int(scene.episode), int(scene.commands_done))
        self._sync('reset_world', new_world=True)
        return response

    def run_transition(self, skill: str, object_id: str, timeout_s: float = 0.0):
        """One skill as a transition of the abstract world (``ocm/sim/run_skill``);
        returns the RunSkill response once the arm state after it has come (lockstep:
        every request the world answered with its scene counts as a command, so the
        reply must count exactly one more than the state before it). Raises
        `ArmConnectionError` when the sim node is missing or restarted or another client
        commanded it meanwhile, and `ArmCommandError` when it refused the request unseen
        (busy, stopping)."""
        self._check_world()
        response = self._call(self._transition, RunSkill.Request(
            skill=skill, object_id=object_id, timeout_s=float(timeout_s)), 'run_skill')
        scene = response.scene
        if not scene.world_id:
            raise ArmCommandError(f'the sim node refused {skill} (code {response.error_code})'
                                  f': {response.error_msg}')
        world_id, episode, count = self._expected
        if (scene.world_id, int(scene.episode)) != (world_id, episode):
            raise ArmConnectionError(f'run_skill: the sim node answered for world '
                                     f'{clip_text(scene.world_id)} episode {scene.episode}, '
                                     f'expected {clip_text(world_id)} episode {episode}; '
                                     'reset the world')
        if int(scene.commands_done) != count + 1:
            raise ArmConnectionError(f'run_skill: the sim node counts {scene.commands_done} '
                                     f'commands, expected {count + 1}: another client '
                                     'commanded it meanwhile; reset the world')
        self._expected = (world_id, episode, count + 1)
        self._sync('run_skill')
        return response

    def forget_state(self) -> None:
        """After a failed command the world is unknown: drop the lockstep state, so that
        every command until the next `reset_world` fails with a clear message."""
        self.state = None
        self._expected = None

    @property
    def world_key(self) -> tuple | None:
        """(world_id, episode, commands_done) of the lockstep state, None before a reset."""
        return self._expected

    # -- ArmInterface ---------------------------------------------------------------------
    def now(self) -> float:
        """Sim time (s) of the state after the last command."""
        return _stamp_s(self._require_state().header.stamp)

    def joint_positions(self) -> np.ndarray:
        state = self._require_state()
        names = list(state.joint_names)
        if not names:
            raise ArmCommandError('the sim node reports no joints: it runs the abstract world '
                                  '(sim_node backend:=abstract), whose skills are '
                                  'transitions (skill backend graph_abstract), not motion')
        values = np.asarray(state.joint_positions, dtype=float)
        if names == list(ur5.ARM_JOINT_NAMES):
            return values.copy()
        return np.array([values[names.index(n)] for n in ur5.ARM_JOINT_NAMES])

    def tcp_pose(self):
        return pose_to_arrays(self._require_state().ee_pose)

    def gripper_on(self) -> bool:
        return bool(self._require_state().suction_on)

    def grasp_detected(self) -> bool:
        return bool(self._require_state().vacuum_seal)

    def set_gripper(self, on: bool) -> None:
        """Switch the vacuum (``ocm/arm/set_suction``), then wait for the state after it."""
        self._check_world()
        response = self._call(self._suction, SetSuction.Request(on=bool(on)), 'set_suction')
        if not response.success:
            raise ArmCommandError(f'set_suction({bool(on)}) refused (code '
                                  f'{response.error_code}): {response.error_msg}')
        self._command_ran('set_suction')

    def wait(self, seconds: float) -> None:
        """Hold the current angles for ``seconds`` of sim time (a hold trajectory)."""
        if seconds < MIN_WAIT_S:
            return
        q = self.joint_positions()
        hold = JointTrajectory(np.array([0.0, float(seconds)]), np.vstack([q, q]),
                               np.zeros((2, 6)))
        result = self.execute_trajectory(hold)
        if result.status not in (ExecutionStatus.DONE, ExecutionStatus.TRACKING_ERROR):
            raise ArmCommandError(f'wait({seconds:g} s) ended {result.status.value}')

    def execute_trajectory(self, trajectory: JointTrajectory, *, deadline=None,
                           cancel: CancelFlag | None = None) -> ExecutionResult:
        return self._follow(trajectory, deadline, cancel, stop_on_contact=False)

    def execute_guarded(self, trajectory: JointTrajectory, *, deadline=None,
                        cancel: CancelFlag | None = None) -> ExecutionResult:
        """The driver's guarded move: the goal stops at the first contact (CONTACT)."""
        return self._follow(trajectory, deadline, cancel, stop_on_contact=True)

    # -- trajectories ---------------------------------------------------------------------
    def _follow(self, trajectory: JointTrajectory, deadline, cancel,
                stop_on_contact: bool) -> ExecutionResult:
        self._check_world()
        self._check_open()
        if cancel is not None and cancel.is_set:
            return ExecutionResult(ExecutionStatus.CANCELED, 0.0)
        times = np.asarray(trajectory.times, dtype=float)
        positions = np.asarray(trajectory.positions, dtype=float)
        start = self.now()
        cut = False
        if deadline is not None:
            remaining = float(deadline) - start
            if remaining <= 0.0:
                return ExecutionResult(ExecutionStatus.TIMEOUT, 0.0)
            if times[-1] > remaining:
                # The motion would outlast the budget: run it up to the deadline only.
                keep = times < remaining
                q_end, _ = trajectory.sample(remaining)
                times = np.concatenate([times[keep], [remaining]])
                positions = np.vstack([positions[keep], q_end])
                cut = True
        goal = Trajectory.Goal(joint_names=list(ur5.ARM_JOINT_NAMES),
                               positions=[float(v) for v in positions.ravel()],
                               time_from_start=[float(t) for t in times],
                               stop_on_contact=bool(stop_on_contact))
        result, reason = self._run_goal(goal, deadline, cancel)
        if len(result.final_positions):
            self._command_ran('follow_joint_trajectory')  # the motion ran: state after it
        code = result.error_code
        error = (float(np.max(np.abs(np.asarray(result.final_positions) - positions[-1])))
                 if len(result.final_positions) == positions.shape[1] else float('nan'))
        duration = float(result.duration)
        if code == Trajectory.Result.CANCELED and reason is not None:
            status = ExecutionStatus.TIMEOUT if reason == 'deadline' else ExecutionStatus.CANCELED
        elif code == Trajectory.Result.SUCCESSFUL:
            status = ExecutionStatus.TIMEOUT if cut else ExecutionStatus.DONE
        elif code == Trajectory.Result.STOPPED_ON_CONTACT:
            status = ExecutionStatus.CONTACT
        elif code == Trajectory.Result.GOAL_TOLERANCE_VIOLATED:
            status = ExecutionStatus.TIMEOUT if cut else ExecutionStatus.TRACKING_ERROR
        elif code == Trajectory.Result.CANCELED:
            raise ArmConnectionError(f'the sim node canceled the trajectory: '
                                     f'{result.error_msg}')
        else:
            raise ArmCommandError(f'the sim node refused the trajectory (code {code}): '
                                  f'{result.error_msg}')
        return ExecutionResult(status, duration, error)

    def _run_goal(self, goal, deadline, cancel):
        """Send ``goal`` and wait for its result; returns (result, why we canceled it:
        None, 'cancel' or 'deadline'). Raises `ArmConnectionError` when the sim node is
        gone meanwhile."""
        client = self._trajectory
        self._wait_for_server(client.server_is_ready, f'action {TRAJECTORY_ACTION}')
        self._heard()
        gone = self._watch(client.server_is_ready)
        world_id = self._expected[0]
        try:
            handle = wait_future(
                client.send_goal_async(goal, feedback_callback=lambda _m: self._heard()),
                self.service_timeout_s, 'trajectory goal', gone)
        except RosCallError as err:
            raise self._lost(client, str(err)) from err
        if not handle.accepted:
            raise ArmCommandError('the sim node rejected the trajectory goal')
        result_future = handle.get_result_async()
        done = threading.Event()
        result_future.add_done_callback(lambda _f: done.set())
        reason = None
        while not done.wait(POLL_S):
            if reason is None:
                if cancel is not None and cancel.is_set:
                    reason = 'cancel'
                elif deadline is not None:
                    with self._cond:
                        newest = self._newest
                    if (newest is not None and newest.world_id == world_id
                            and _stamp_s(newest.header.stamp) >= deadline):
                        reason = 'deadline'
                if reason is not None:
                    handle.cancel_goal_async()
            with self._cond:
                newest = self._newest
            why = gone()
            if newest is not None and newest.world_id != world_id:
                why = f'the sim node restarted (world {clip_text(newest.world_id)})'
            if why and not done.is_set():
                # Ask the sim to stop the motion too: a sim that is only slow would
                # otherwise finish a trajectory nobody counts (commands_done one ahead).
                # Not once closing: the client is being destroyed (an unretrieved error).
                if not self._closed and not self.stopping_reason():
                    handle.cancel_goal_async()
                result_future.cancel()
                raise self._lost(client, f'the sim node stopped answering during a '
                                         f'trajectory: {why}')
            if self._closed:
                raise ArmConnectionError('the arm interface was closed during a trajectory')
        response = result_future.result()
        if response is None:
            raise ArmConnectionError('the trajectory result was lost')
        return response.result, reason

    # -- shutdown -----------------------------------------------------------------------
    def close(self) -> None:
        """Stop the private executor and destroy the node (idempotent)."""
        if self._closed:
            return
        self._closed = True
        with self._cond:
            self._cond.notify_all()
        if not self._spinner.stop_spinning():
            # The spin thread is still inside a callback: the executor and the node stay
            # (destroying them under a running callback is a use after free in C++).
            self.node.get_logger().warning('arm interface: closed without destroying its '
                                           'node; a callback was still running')
            return
        self._executor.shutdown(timeout_sec=1.0)
        try:
            self._trajectory.destroy()
            self.node.destroy_node()
        except Exception:  # noqa: BLE001 - the context may be down already
            pass
        if self._own_context:
            self.context.try_shutdown()
