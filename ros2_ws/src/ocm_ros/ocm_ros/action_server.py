"""rclpy's ActionServer without the costs per goal that its result is no part of.

Shared by the skill server (ExecuteSkill) and the sim node (its joint-trajectory
controller): both serve a goal per command, hundreds a second in training and motion, and
rclpy 7.1's per-goal bookkeeping grew with every kept goal.
"""
from __future__ import annotations

import inspect
import threading
from typing import Callable

import numpy as np
from rclpy.action import ActionServer
from rclpy.logging import LoggingSeverity

from ocm_core.limits import clip_text


class _GoalIdBytes(np.ndarray):
    """A goal id's 16 bytes (a uint8 array) whose ``str`` is that of a list.

    rclpy 7.1's ActionServer formats the goal id into its debug lines whether debug is
    on or not, five times per goal, and numpy's ``str`` of an array costs about 50 µs.
    """

    def __str__(self) -> str:
        return str(self.tolist())

    def __format__(self, spec: str) -> str:
        return format(str(self), spec)


def cheap_to_format(goal_id) -> None:
    """Make a ``unique_identifier_msgs/UUID``'s bytes a `_GoalIdBytes` (in place).

    Not through the ``uuid`` setter: without ``ROS_PYTHON_CHECK_FIELDS=1`` (the default, and
    every message rclpy deserialises) it stores ``numpy.array(value)``, a plain ndarray
    again, and the goal ids were formatted by numpy after all.
    """
    goal_id._uuid = np.asarray(goal_id.uuid, dtype=np.uint8).view(_GoalIdBytes)


class KeptResultsActionServer(ActionServer):
    """rclpy's ActionServer, minus three costs per goal that its result is no part of.

    Kept results: rclpy 7.1 registers the result future of every goal it keeps
    (``result_timeout_s``) with the server, and the executor sets itself on each of them
    every time it takes the server's data (a goal, a result request, an expiry): with the
    2 s of goals kept at a few hundred goals a second, 0.2 ms per take and 0.3 ms of
    every goal (py-spy, ``bench/profile_skill_server.py``), growing with the retention.
    Here no result future is registered.

    The result response: a result future with an executor hands its done callback (the
    result response of a waiting result request) to that executor as a new task, so the
    result waited for a wake-up of the spin thread and, on a MultiThreadedExecutor, a
    hand-off to its pool (``bench/bench_arm_commands.py`` times it on the sim node's
    trajectory action). Without an executor the future sends it at once, from the thread
    that sets the result (the end of the execute callback) or that takes a request for a
    goal already finished.

    Goal ids: with its debug lines off, the goal ids of the goal and result requests it
    takes are `_GoalIdBytes`, which its unconditional debug formatting turns into text in
    1 µs instead of 50 µs (0.3 ms per goal). With debug on, they stay as they are. (The
    message's C converter asserts the exact type name numpy.ndarray; the pinned wheels are
    built without asserts, and a debug build of them would abort on the first goal.)

    Quick goals (``execute_inline() -> True``, e.g. the abstract model's transitions,
    microseconds each): the execute callback runs in the thread that took the goal, once
    the rest of that take (a cancel or result request taken with the goal) is processed,
    instead of as a new executor task handed to the thread pool: a wake-up of the spin
    thread, a wait-set rebuild and a hand-off less per goal. A cancel taken with its goal
    still comes first ("canceled before it started"), as rclpy orders them. It needs
    plain (not ``async``) callbacks: a take that suspended would leave its deferred goals
    to another take or thread, so coroutine callbacks are refused with ``execute_inline``.
    """

    def __init__(self, *args, execute_inline: Callable[[], bool] | None = None,
                 **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if execute_inline is not None:
            for callback in (self._goal_callback, self._cancel_callback,
                             self._handle_accepted_callback, self._execute_callback):
                if inspect.iscoroutinefunction(callback):
                    raise ValueError('execute_inline needs plain callbacks, not the '
                                     f'coroutine {callback.__qualname__}')
        self._execute_inline = execute_inline
        self._take = threading.local()  # .deferred: the quick goals of the take running

    async def execute(self, taken_data):
        deferred = self._take.deferred = []
        try:
            await super().execute(taken_data)
        finally:
            self._take.deferred = None
            for execute_callback, goal_handle in deferred:
                await self._execute_goal(execute_callback, goal_handle)

    def notify_execute(self, goal_handle, execute_callback) -> None:
        deferred = getattr(self._take, 'deferred', None)
        if deferred is None or self._execute_inline is None or not self._execute_inline():
            super().notify_execute(goal_handle, execute_callback)
            return
        execute_callback = execute_callback or self._execute_callback
        if execute_callback is not None:
            deferred.append((execute_callback, goal_handle))

    def take_data(self):
        data = super().take_data()
        if not self._logger.is_enabled_for(LoggingSeverity.DEBUG):
            for kind in ('goal', 'result'):
                if kind in data:
                    cheap_to_format(data[kind][1].goal_id)
        return data

    def _send_result_response(self, request_header, future) -> None:
        """rclpy's, which catches RCLError only; here it runs inside ``set_result`` (the
        end of an execute callback) or the take of a result request, where anything
        raised would be lost as a warning or end the server's take of that batch: a
        response that cannot be sent (a handle gone at shutdown, ...) is logged."""
        try:
            super()._send_result_response(request_header, future)
        except Exception as err:  # noqa: BLE001 - see the docstring
            self._logger.warning(f'result response not sent: {type(err).__name__}: '
                                 f'{clip_text(err, 200)}')

    def add_future(self, future) -> None:
        """Not registered, and no executor: its done callbacks run when it is set."""

    def remove_future(self, future) -> None:
        """Nothing registered: nothing to remove."""
