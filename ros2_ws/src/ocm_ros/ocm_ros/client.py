"""Client helpers that hide the rclpy goal/result plumbing (as nav2_simple_commander does).

`RosSession` owns an rclpy context, one node (no parameter services) and an executor
(rclpy's EventsExecutor by default; multi- or single-threaded on request) spinning in a
background thread. A call waits on a
`threading.Event` set by its future's done-callback, in slices of `POLL_S`; between
slices it checks that the server is still there (still in the ROS graph
and, when the caller started it and says so, its process still running). A server that
dies ends the wait with `ServerDiedError` within a few seconds (the loopback Fast DDS
profile drops a silent participant after 2 s) instead of at the timeout, and no wait
outlasts the caller's timeout. `SkillClient` adds the ocm services and the ExecuteSkill
action on top.

    with RosSession('my_client') as session:
        skills = SkillClient(session)
        result = skills.execute('pick', 'yellow_cube')
        if not result.success:
            print(result.error_code, result.error_msg)
"""
from __future__ import annotations

import atexit
import contextlib
import sys
import threading
import time
from typing import Any, Callable, Mapping
import uuid

from action_msgs.msg import GoalStatus
import rclpy
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.context import Context
from rclpy.executors import (
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.task import Future

from ocm_core.limits import clip_text

#: Seconds between checks that the server is still there while a call waits.
POLL_S = 0.1
#: A server missing from the graph this long counts as dead (rides over a discovery blip).
GONE_CONFIRM_S = 0.5
#: How long a client holds its first request after it first sees a server ready. Ready
#: means matched on the client's side; the server's response writer may not have matched
#: the client's reader yet, and Fast DDS drops a response it cannot match within 100 ms
#: (ros2/rmw_fastrtps#390; ros2/rmw_cyclonedds#74 is the same race). CI lost a first
#: request to a just-started skill server that way, on a loaded machine.
DISCOVERY_SETTLE_S = 0.25


class DiscoverySettle:
    """Remembers when each client first saw its server ready, and holds the first
    requests until `DISCOVERY_SETTLE_S` have passed since (once per appearance). A server
    counts as new again when a call finds it gone, and after `forget` (a call that failed
    on it: it may come back between two calls, unseen). Thread-safe."""

    def __init__(self, settle_s: float = DISCOVERY_SETTLE_S) -> None:
        self.settle_s = settle_s
        self._ready_since: dict[Any, float] = {}
        self._lock = threading.Lock()

    def wait_ready(self, key: Any, is_ready: Callable[[], bool],
                   wait: Callable[[], bool]) -> bool:
        """True once the server of ``key`` is ready and settled; False when ``wait()``
        (which blocks until ready or its own bound) gives up."""
        return self.wait_all([(key, is_ready, wait)])

    def wait_all(self, servers: list[tuple[Any, Callable[[], bool], Callable[[], bool]]]
                 ) -> bool:
        """`wait_ready` for several ``(key, is_ready, wait)`` at once, with one settle
        for all of them (an action's services appear together)."""
        for key, is_ready, wait in servers:
            if not is_ready():
                self.forget(key)
                if not wait():
                    return False
        now = time.monotonic()
        with self._lock:
            since = max(self._ready_since.setdefault(key, now) for key, _r, _w in servers)
        left = self.settle_s - (time.monotonic() - since)
        if left > 0.0:
            time.sleep(left)
        return True

    def forget(self, *keys: Any) -> None:
        """The servers of ``keys`` (none given: of every client) count as new at the next
        call."""
        with self._lock:
            if not keys:
                self._ready_since.clear()
            for key in keys:
                self._ready_since.pop(key, None)

    @contextlib.contextmanager
    def forgetting(self, *keys: Any, errors: type[BaseException] | tuple = Exception):
        """A call on the servers of ``keys``: when it raises one of ``errors`` they are
        forgotten (a failed server may be back, new, before the next call)."""
        try:
            yield
        except errors:
            self.forget(*keys)
            raise


def _events_executor(context: Context) -> Any:
    """rclpy's experimental EventsExecutor (C++): about a third less client CPU per call.

    Only ever spun by `spin_once` with a timeout: its ``spin()`` busy-loops when idle in
    rclpy 7.1, and a process that exits while a thread is inside it aborts, so the session
    stops and joins its thread before the executor and the context go.
    """
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


#: Executors a `RosSession` can spin with, by name: factory(context).
EXECUTORS = {
    'multi': lambda context: MultiThreadedExecutor(num_threads=2, context=context),
    'single': lambda context: SingleThreadedExecutor(context=context),
    'events': _events_executor,
}


class SpinThread:
    """Spins ``executor`` (with ``node`` added) by ``spin_once(poll_s)`` in a daemon
    thread, from `start` until `stop`; one failed callback is logged, not fatal.

    Never ``spin()``: the EventsExecutor's busy-loops when idle (rclpy 7.1). `stop` joins
    the thread and then shuts the executor down; call it before the node is destroyed
    and the context shut down, on every exit path: a process whose thread is still inside
    the EventsExecutor, or whose executor outlives its node, aborts ("terminate called
    without an active exception").
    """

    def __init__(self, executor: Any, node: Node, name: str, poll_s: float = 0.1) -> None:
        self.executor = executor
        self.node = node
        self.poll_s = float(poll_s)
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=name, daemon=True)

    @property
    def stopping(self) -> bool:
        """True once `stop` was called."""
        return self._stopping.is_set()

    def start(self) -> None:
        """Start spinning in the background thread."""
        self._thread.start()

    def _spin(self) -> None:
        context = self.node.context
        while not self._stopping.is_set() and context.ok():
            try:
                self.executor.spin_once(timeout_sec=self.poll_s)
            except ExternalShutdownException:
                return
            except Exception as err:  # noqa: BLE001 - keep serving the other entities
                if self._stopping.is_set() or not context.ok():
                    return
                self.node.get_logger().warning(f'executor: {clip_text(err, 200)}')

    def join(self, timeout_s: float = 5.0) -> None:
        """Wait for the spin thread to end (after `stop`, or the context going down)."""
        if self._thread.ident is not None:  # started
            self._thread.join(timeout=timeout_s)

    def stop_spinning(self, join_timeout_s: float = 5.0) -> bool:
        """End the spin loop and join the thread; the executor stays (idempotent).
        Returns False, with a warning in the node's log, when the thread is still inside a
        callback after ``join_timeout_s``. The multi-threaded executor runs callbacks in
        its own pool: for it the join covers the spin thread only."""
        self._stopping.set()
        self.join(join_timeout_s)
        if self._thread.is_alive():
            self.node.get_logger().warning(
                f'spin thread {self._thread.name} still runs a callback after '
                f'{join_timeout_s:g} s; shutting its executor down anyway')
            return False
        return True

    def stop(self, shutdown_timeout_s: float = 2.0, join_timeout_s: float = 5.0) -> bool:
        """Join the spin thread, then shut the executor down (idempotent). Returns whether
        the thread ended in time (`stop_spinning`)."""
        joined = self.stop_spinning(join_timeout_s)
        self.executor.shutdown(timeout_sec=shutdown_timeout_s)
        return joined


class RosCallError(RuntimeError):
    """A service or action call did not produce a response (no server, timeout, rejected)."""


class ServerDiedError(RosCallError):
    """The server went away while a call waited for its answer."""


class ServerWatch:
    """Says why a server is gone, or None while it is there.

    Args:
        in_graph: True while the ROS graph still offers the server (``service_is_ready``,
            ``server_is_ready``).
        process_alive: True while the server's process runs, when the caller started it.
    """

    def __init__(self, in_graph: Callable[[], bool],
                 process_alive: Callable[[], bool] | None = None) -> None:
        self._in_graph = in_graph
        self._process_alive = process_alive
        self._missing_since: float | None = None

    def __call__(self) -> str | None:
        if self._process_alive is not None and not self._process_alive():
            return 'its process exited'
        if self._in_graph():
            self._missing_since = None
            return None
        now = time.monotonic()
        if self._missing_since is None:
            self._missing_since = now
        elif now - self._missing_since >= GONE_CONFIRM_S:
            return 'it left the ROS graph'
        return None


def _check_seconds(name: str, value: float) -> None:
    """A wait bound must be a number >= 0 (inf: no bound); NaN would wait for ever."""
    if not value >= 0.0:
        raise ValueError(f'{name} must be a number of seconds >= 0, got {value!r}')


def wait_future(future: Future, timeout_s: float, what: str,
                gone: Callable[[], str | None] | None = None) -> Any:
    """Block until ``future`` is done (spun elsewhere) and return its result.

    Waits on an Event set by the future's done-callback, in slices of POLL_S; between
    slices ``gone()`` (e.g. a `ServerWatch`) may end the wait with `ServerDiedError`.
    After ``timeout_s`` it raises `RosCallError`; either way the future is cancelled.
    """
    done = threading.Event()
    if future.done():
        # Not through add_done_callback: on a done future whose executor is set (the one
        # that took the response) it runs the callback as a new task of that executor.
        done.set()
    else:
        future.add_done_callback(lambda _f: done.set())
    start = time.monotonic()
    deadline = start + timeout_s
    while not done.wait(max(0.0, min(POLL_S, deadline - time.monotonic()))):
        reason = gone() if gone is not None else None
        if future.done():
            break
        if reason:
            future.cancel()
            raise ServerDiedError(f'{what}: server died while waiting for the answer '
                                  f'({reason}, noticed after '
                                  f'{time.monotonic() - start:.1f} s)')
        if time.monotonic() >= deadline:
            future.cancel()
            raise RosCallError(f'{what}: no answer within {timeout_s:.1f} s')
    if future.cancelled():
        raise RosCallError(f'{what}: the call was cancelled')
    if future.exception() is not None:
        raise RosCallError(f'{what}: {future.exception()}')
    return future.result()


class LockedActionClient(ActionClient):
    """An ActionClient that records each request before its response can be handled.

    rclpy 7.1 sends a goal, result or cancel request and only then records its sequence
    number. A response that the executor thread takes in between is dropped ("Ignoring
    unexpected goal response") and its future never completes (ros2/rclpy#1123; upstream
    fixed it with a lock, ros2/rclpy#1308). The same here: a request is sent and recorded
    under one lock, and a response is handled only once that lock is free.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._request_lock = threading.Lock()

    def send_goal_async(self, *args: Any, **kwargs: Any) -> Future:
        with self._request_lock:
            return super().send_goal_async(*args, **kwargs)

    def _get_result_async(self, goal_handle: Any) -> Future:
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    def _cancel_goal_async(self, goal_handle: Any) -> Future:
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    async def execute(self, taken_data: Any) -> None:
        with self._request_lock:  # a request being sent is recorded once this returns
            pass
        try:
            await super().execute(taken_data)
        except Exception as err:  # noqa: BLE001 - see `_never_raise`
            self._logger.warning(f'action client: a response was not handled: '
                                 f'{type(err).__name__}: {clip_text(err, 200)}')

    # rclpy's bookkeeping of a request whose future a caller cancelled (a timeout, a server
    # that died, an interrupt) checks a key and then reads or deletes it from another
    # thread than the one that removes it: a KeyError in that window would be raised in an
    # executor task, and rclpy 7.1's EventsExecutor dies with SIGSEGV on a task that raises
    # (ros2/rclpy#1641). The request is gone either way; these never raise.
    def _remove_pending_goal_request(self, future: Future) -> None:
        _never_raise(super()._remove_pending_goal_request, future)

    def _remove_pending_cancel_request(self, future: Future) -> None:
        _never_raise(super()._remove_pending_cancel_request, future)

    def _remove_pending_result_request(self, future: Future) -> None:
        _never_raise(super()._remove_pending_result_request, future)


def _never_raise(method: Callable[[Future], None], future: Future) -> None:
    """``method(future)``; the KeyError (or ValueError of a future list) of a request
    that another thread removed first is ignored."""
    try:
        method(future)
    except (LookupError, ValueError):
        pass


def _type_name(interface: Any) -> str:
    """``pkg/kind/Name`` of an interface class, as the ROS graph reports types."""
    module = interface.__module__.split('.')
    return f'{module[0]}/{module[1].lstrip("_")}/{interface.__name__}'


#: Sessions not closed yet: closed at interpreter exit (see `_close_open_sessions`).
_OPEN_SESSIONS: set = set()
_OPEN_SESSIONS_LOCK = threading.Lock()


@atexit.register
def _close_open_sessions() -> None:
    """Close every session still open when the interpreter exits.

    Its spin thread is a daemon; one still inside the (C++) EventsExecutor when the
    interpreter finalises aborts the process ("terminate called without an active
    exception", exit code -6). atexit hooks run before that, once the other threads ended.
    """
    with _OPEN_SESSIONS_LOCK:
        sessions = list(_OPEN_SESSIONS)
    for session in sessions:
        try:
            session.close()
        except Exception:  # noqa: BLE001 - exiting anyway; close the others
            pass


def _quiet_half_built_futures(unraisable: Any) -> None:
    """``sys.unraisablehook``: rclpy 7.1's ``Future.__del__`` reads attributes that
    ``Future.__init__`` sets. A KeyboardInterrupt raised inside ``__init__`` (a second
    Ctrl-C, which stops a process at once, can land in any ``call_async``) leaves a future
    without them, and its ``__del__`` printed an AttributeError traceback when it was
    collected. That one is dropped; every other goes to the hook that was there before."""
    exc = unraisable.exc_value
    if (unraisable.object is Future.__del__ and isinstance(exc, AttributeError)
            and getattr(exc, 'name', None) in ('_exception', '_exception_fetched')):
        return
    _previous_unraisablehook(unraisable)


if getattr(sys.unraisablehook, '__name__', '') != _quiet_half_built_futures.__name__:
    _previous_unraisablehook = sys.unraisablehook  # not twice (a reload of this module)
    sys.unraisablehook = _quiet_half_built_futures


class PendingCall:
    """A service request sent by `RosSession.start_service_call`: ``finish()`` waits for
    its answer; ``cancel()`` forgets it (the client keeps no entry for its answer)."""

    def __init__(self, finish: Callable[[], Any], client: Any, future: Future) -> None:
        self.finish = finish
        self._client = client
        self._future = future

    def cancel(self) -> None:
        """Drop the request: its answer, if one still comes, is ignored (idempotent)."""
        self._client.remove_pending_request(self._future)
        self._future.cancel()


class RosSession:
    """An rclpy context with one node spun by an executor in a background thread.

    Args:
        node_name: name of the session's node.
        domain_id: DDS domain; None uses ROS_DOMAIN_ID from the environment.
        args: ROS command-line arguments (``--ros-args ...``).
        executor: ``'events'`` (rclpy's experimental EventsExecutor, `_events_executor`:
            about a third less client CPU per call than the others), ``'multi'`` (a
            MultiThreadedExecutor with 2 threads) or ``'single'`` (a
            SingleThreadedExecutor); the session's callbacks only complete futures, so one
            thread serves them (``bench/bench_graph.py --executor`` compares them).
    """

    def __init__(self, node_name: str = 'ocm_client', domain_id: int | None = None,
                 args: list[str] | None = None, executor: str = 'events') -> None:
        if executor not in EXECUTORS:
            raise ValueError(f'executor must be one of {sorted(EXECUTORS)}, got {executor!r}')
        self.context = Context()
        init_kwargs = {'args': args, 'context': self.context}
        if domain_id is not None:
            init_kwargs['domain_id'] = domain_id
        rclpy.init(**init_kwargs)
        # A client node: no parameter services (six more entities in every wait set).
        self.node = Node(node_name, context=self.context, start_parameter_services=False)
        self._init_clients()
        self.executor = EXECUTORS[executor](self.context)
        self.executor.add_node(self.node)
        self._spinner = SpinThread(self.executor, self.node, f'{node_name}_spin')
        with _OPEN_SESSIONS_LOCK:
            _OPEN_SESSIONS.add(self)
        self._spinner.start()

    def _init_clients(self) -> None:
        """The client bookkeeping (before any call; `NodeSession` shares it)."""
        self.callback_group = ReentrantCallbackGroup()
        # Clients live as long as the session: destroying one while the executor thread
        # may still take its feedback is a known rclpy race that kills the spin thread.
        self._clients: dict = {}
        self._clients_lock = threading.Lock()
        self._settle = DiscoverySettle()

    def _client(self, kind: str, interface: Any, name: str) -> Any:
        """The session's client for (kind, type, name), created on first use."""
        key = (kind, interface, name)
        with self._clients_lock:
            if key not in self._clients:
                if kind == 'service':
                    self._clients[key] = self.node.create_client(
                        interface, name, callback_group=self.callback_group)
                else:
                    self._clients[key] = LockedActionClient(
                        self.node, interface, name, callback_group=self.callback_group)
            return self._clients[key]

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float,
                 period_s: float = 0.02) -> bool:
        """Poll ``predicate`` every ``period_s``: True once it holds, False after
        ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                return False
            time.sleep(period_s)
        return True

    def call_service(self, srv_type: Any, name: str, request: Any,
                     timeout_s: float = 10.0, wait_s: float = 5.0,
                     process_alive: Callable[[], bool] | None = None) -> Any:
        """Call a service and return the response.

        Waits up to ``wait_s`` for the server to appear, then up to ``timeout_s`` for the
        answer. Raises `ServerDiedError` when the server leaves the graph (or
        ``process_alive()`` turns False) meanwhile, `RosCallError` on no answer.
        """
        return self.start_service_call(srv_type, name, request, timeout_s, wait_s,
                                       process_alive).finish()

    def start_service_call(self, srv_type: Any, name: str, request: Any,
                           timeout_s: float = 10.0, wait_s: float = 5.0,
                           process_alive: Callable[[], bool] | None = None
                           ) -> 'PendingCall':
        """`call_service` in two halves: waits for the server and sends the request now,
        and returns a `PendingCall`, whose ``finish()`` waits up to ``timeout_s`` for the
        answer and returns it (the errors of `call_service`), so the caller can work
        meanwhile, and whose ``cancel()`` drops a request that is no longer wanted."""
        _check_seconds('timeout_s', timeout_s)
        _check_seconds('wait_s', wait_s)
        try:
            client = self._client('service', srv_type, name)
        except Exception as err:  # noqa: BLE001 - rclpy raises RCLError for a type clash
            if 'incompatible type' not in str(err):
                raise
            # This process already knows the service under another type.
            self._raise_unavailable('service', name, srv_type,
                                    self.node.get_service_names_and_types(), 0.0)
        if not self.wait_until_ready(client, wait_s):
            self._raise_unavailable('service', name, srv_type,
                                    self.node.get_service_names_and_types(), wait_s)
        future = client.call_async(request)
        watch = ServerWatch(client.service_is_ready, process_alive)

        def finish() -> Any:
            with self._settle.forgetting(client, errors=RosCallError):
                return wait_future(future, timeout_s, f"service '{name}'", watch)
        return PendingCall(finish, client, future)

    def send_goal(self, action_type: Any, name: str, goal: Any, timeout_s: float = 60.0,
                  wait_s: float = 5.0,
                  feedback: Callable[[Any], None] | None = None,
                  process_alive: Callable[[], bool] | None = None,
                  via_services: bool = False) -> tuple[int, Any]:
        """Send an action goal and wait for its result: returns ``(status, result)``.

        Waits up to ``wait_s`` for the server to appear; ``timeout_s`` then bounds the
        whole goal (acceptance and result). On a timeout the goal is cancelled. Raises
        `ServerDiedError` when the server goes away meanwhile.

        ``via_services`` (without ``feedback``): the goal goes through the action's own
        services (``<name>/_action/send_goal``, ``get_result``, ``cancel_goal``) instead
        of an rclpy ActionClient. It is the same action protocol for the server, without
        the client's goal-status subscription: every status message lists every goal
        whose result the server still keeps, and converting it to Python costs the
        client about 18 µs per goal listed, several times per goal
        (``bench/bench_graph.py``). rclpy's service clients record a request under a
        lock, so ros2/rclpy#1123 does not apply.
        """
        _check_seconds('timeout_s', timeout_s)
        _check_seconds('wait_s', wait_s)
        if via_services and feedback is None:
            return self._send_goal_via_services(action_type, name, goal, timeout_s, wait_s,
                                                process_alive)
        client = self._client('action', action_type, name)
        if not self.wait_until_ready(client, wait_s):
            from rclpy.action import get_action_names_and_types
            self._raise_unavailable('action server', name, action_type,
                                    get_action_names_and_types(self.node), wait_s)
        with self._settle.forgetting(client, errors=RosCallError):
            return self._send_goal_with(client, name, goal, timeout_s, wait_s, feedback,
                                        process_alive)

    def _send_goal_with(self, client, name, goal, timeout_s, wait_s, feedback,
                        process_alive) -> tuple[int, Any]:
        deadline = time.monotonic() + timeout_s
        watch = ServerWatch(client.server_is_ready, process_alive)
        handle = wait_future(
            client.send_goal_async(
                goal, feedback_callback=self._guarded_feedback(feedback) if feedback
                else None),
            min(wait_s, timeout_s), f"goal to '{name}'", watch)
        if not handle.accepted:
            raise RosCallError(f"goal to '{name}' was rejected")
        try:
            response = wait_future(handle.get_result_async(),
                                   max(0.0, deadline - time.monotonic()),
                                   f"result of '{name}'", watch)
        except ServerDiedError:
            raise
        except RosCallError:
            handle.cancel_goal_async()  # best effort: stop the arm we no longer wait for
            raise
        return response.status, response.result

    def wait_until_ready(self, client: Any, timeout_s: float, *more_clients: Any) -> bool:
        """Wait up to ``timeout_s`` for the server of ``client`` (a service or action
        client on this session's node), then let discovery settle (`DiscoverySettle`: a
        goal or request sent at once may lose its response or first feedback). True once
        ready; the settle is waited once per appearance of the server. ``more_clients``
        (an action's services, which appear together) settle in the same wait."""
        def readiness(one: Any) -> tuple[Any, Callable[[], bool], Callable[[], bool]]:
            if hasattr(one, 'server_is_ready'):
                ready, wait = one.server_is_ready, one.wait_for_server
            else:
                ready, wait = one.service_is_ready, one.wait_for_service
            return one, ready, lambda: wait(timeout_sec=timeout_s)
        return self._settle.wait_all([readiness(one) for one in (client, *more_clients)])

    def forget_servers(self) -> None:
        """Every server counts as new at its next call, so the first calls settle again
        (after a fault: a restarted peer is new to every client)."""
        self._settle.forget()

    def _guarded_feedback(self, feedback: Callable[[Any], None]) -> Callable[[Any], None]:
        """The action client's feedback callback: ``feedback(msg.feedback)``, and an
        exception it raises is logged, never handed to the executor. rclpy 7.1's
        EventsExecutor dies with SIGSEGV on a task that raises while it serves exactly
        one node (ros2/rclpy#1641, fixed upstream in #1718 after Jazzy's wheels)."""
        def on_feedback(msg: Any) -> None:
            try:
                feedback(msg.feedback)
            except Exception as err:  # noqa: BLE001 - the goal goes on without it
                self.node.get_logger().warning(
                    f'feedback callback raised {type(err).__name__}: {clip_text(err, 200)}')
        return on_feedback

    def _send_goal_via_services(self, action_type: Any, name: str, goal: Any,
                                timeout_s: float, wait_s: float,
                                process_alive: Callable[[], bool] | None) -> tuple[int, Any]:
        """`send_goal` over the action's services (see there)."""
        impl = action_type.Impl
        send = self._client('service', impl.SendGoalService, f'{name}/_action/send_goal')
        results = self._client('service', impl.GetResultService, f'{name}/_action/get_result')
        if not self.wait_until_ready(send, wait_s, results):
            from rclpy.action import get_action_names_and_types
            self._raise_unavailable('action server', name, action_type,
                                    get_action_names_and_types(self.node), wait_s)
        with self._settle.forgetting(send, results, errors=RosCallError):
            return self._goal_over_services(impl, send, results, name, goal, timeout_s,
                                            wait_s, process_alive)

    def _goal_over_services(self, impl, send, results, name, goal, timeout_s, wait_s,
                            process_alive) -> tuple[int, Any]:
        deadline = time.monotonic() + timeout_s
        watch = ServerWatch(lambda: send.service_is_ready() and results.service_is_ready(),
                            process_alive)
        request = impl.SendGoalService.Request(goal=goal)
        request.goal_id.uuid = list(uuid.uuid4().bytes)  # the client names the goal
        goal_id = request.goal_id
        accepted = wait_future(send.call_async(request), min(wait_s, timeout_s),
                               f"goal to '{name}'", watch)
        if not accepted.accepted:
            raise RosCallError(f"goal to '{name}' was rejected")
        try:
            response = wait_future(
                results.call_async(impl.GetResultService.Request(goal_id=goal_id)),
                max(0.0, deadline - time.monotonic()), f"result of '{name}'", watch)
        except ServerDiedError:
            raise
        except RosCallError:  # best effort: stop the arm we no longer wait for
            cancel = self._client('service', impl.CancelGoalService,
                                  f'{name}/_action/cancel_goal')
            request = impl.CancelGoalService.Request()
            request.goal_info.goal_id = goal_id
            cancel.call_async(request)
            raise
        return response.status, response.result

    def _raise_unavailable(self, kind: str, name: str, wanted: Any,
                           names_and_types: list[tuple[str, list[str]]],
                           wait_s: float) -> None:
        """Explain why nothing answered: no server at all, or one of another type."""
        wanted_name = _type_name(wanted)
        full_name = name if name.startswith('/') else self.node.get_namespace().rstrip('/') \
            + '/' + name
        for other, types in names_and_types:
            # The graph lists our own client's type too; any other type is the server's.
            others = [t for t in types if t != wanted_name]
            if other == full_name and others:
                raise RosCallError(f"{kind} '{name}' has type {', '.join(others)}, not "
                                   f'{wanted_name}: the request type is wrong')
        raise RosCallError(f"{kind} '{name}' ({wanted_name}) is not available after "
                           f'{wait_s:.1f} s')

    def close(self) -> None:
        """Stop spinning and shut the context down (idempotent)."""
        with _OPEN_SESSIONS_LOCK:
            _OPEN_SESSIONS.discard(self)
        self._spinner.stop()
        with self._clients_lock:
            for (kind, _type, _name), client in self._clients.items():
                if kind == 'action':
                    client.destroy()
                else:
                    self.node.destroy_client(client)
            self._clients.clear()
        self.node.destroy_node()
        self.context.try_shutdown()
        self._spinner.join()

    def __enter__(self) -> 'RosSession':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NodeSession(RosSession):
    """`RosSession`'s calls, made by an existing node spun by its caller's executor.

    Uses RosSession's client bookkeeping (``_clients``); ``close`` destroys the clients
    only, the node and the context belong to the caller.
    """

    def __init__(self, node: Node) -> None:  # noqa: D107 - no context, no spin thread
        self.node = node
        self.context = node.context
        self._init_clients()

    def close(self) -> None:
        with self._clients_lock:
            for (kind, _type, _name), client in self._clients.items():
                if kind == 'action':
                    client.destroy()
                else:
                    self.node.destroy_client(client)
            self._clients.clear()


class SkillClient:
    """The ocm graph's services and the ExecuteSkill action behind plain method calls.

    Names default to the ones the ocm nodes use; a namespace prefix can be given.

    Args:
        session: the RosSession that carries the calls.
        namespace: prefix of the interface names.
        timeout_s: bound on every call (skills, resets, rewards, tasks).
        processes: the server processes when the caller started them, by node name
            (``skill_server``, ``reward_node``; e.g. ``Graph.processes``): anything with
            ``alive()``. A call then also ends as soon as its server's process exits.
        goals_via_services: send ExecuteSkill goals without feedback through the
            action's services (`RosSession.send_goal` ``via_services``; the learner node).
    """

    def __init__(self, session: RosSession, namespace: str = '/ocm',
                 timeout_s: float = 120.0, processes: Mapping[str, Any] | None = None,
                 goals_via_services: bool = False) -> None:
        from ocm_interfaces.action import ExecuteSkill
        from ocm_interfaces.srv import ComputeReward, ResetWorld, RunSkill, SetTask

        self.session = session
        self.ns = namespace.rstrip('/')
        self.timeout_s = timeout_s
        self.processes = dict(processes or {})
        self.goals_via_services = goals_via_services
        self._types = {'ExecuteSkill': ExecuteSkill, 'RunSkill': RunSkill,
                       'ResetWorld': ResetWorld, 'SetTask': SetTask,
                       'ComputeReward': ComputeReward}

    def _alive(self, node: str) -> Callable[[], bool] | None:
        process = self.processes.get(node)
        return None if process is None else process.alive

    def execute(self, skill: str, object_id: str = '', timeout_s: float = 0.0,
                feedback: Callable[[Any], None] | None = None) -> Any:
        """Run a skill through the ExecuteSkill action; returns its result message.

        ``timeout_s`` is the skill's own budget on the server (0: the server default).
        """
        action = self._types['ExecuteSkill']
        goal = action.Goal(skill=skill, object_id=object_id, timeout_s=float(timeout_s))
        status, result = self.session.send_goal(
            action, f'{self.ns}/execute_skill', goal, timeout_s=self.timeout_s,
            feedback=feedback, process_alive=self._alive('skill_server'),
            via_services=self.goals_via_services)
        if status == GoalStatus.STATUS_UNKNOWN:
            # The server does not know the goal (it restarted, or its result expired):
            # the result is rclpy's empty default, not an answer.
            raise RosCallError(f"result of '{self.ns}/execute_skill': the server does not "
                               'know the goal (restarted, or its result expired)')
        return result

    def run_skill(self, skill: str, object_id: str = '', timeout_s: float = 0.0) -> Any:
        """Run a skill through the RunSkill service; returns the response."""
        srv = self._types['RunSkill']
        return self.session.call_service(
            srv, f'{self.ns}/run_skill',
            srv.Request(skill=skill, object_id=object_id, timeout_s=float(timeout_s)),
            timeout_s=self.timeout_s, process_alive=self._alive('skill_server'))

    def reset_world(self, seed: int = -1) -> Any:
        """Reset the world with a seed; returns the response (with the new scene)."""
        srv = self._types['ResetWorld']
        return self.session.call_service(srv, f'{self.ns}/reset_world',
                                         srv.Request(seed=int(seed)),
                                         timeout_s=self.timeout_s,
                                         process_alive=self._alive('skill_server'))

    def set_task(self, task: str = '', task_yaml: str = '', initial_scene: Any = None) -> Any:
        """Select the active task on the reward node (built-in name, path or YAML text).

        ``initial_scene`` (a SceneState) anchors the target configuration's
        ``anchor: initial`` members; without it the next scene scored does.
        """
        srv = self._types['SetTask']
        request = srv.Request(task=task, task_yaml=task_yaml)
        if initial_scene is not None:
            request.initial_scene = initial_scene
        return self.session.call_service(srv, f'{self.ns}/set_task', request,
                                         timeout_s=self.timeout_s,
                                         process_alive=self._alive('reward_node'))

    def compute_reward(self, scene: Any) -> Any:
        """OCM reward of a SceneState against the active task."""
        return self.start_compute_reward(scene).finish()

    def start_compute_reward(self, scene: Any, wait_s: float = 5.0) -> PendingCall:
        """`compute_reward` sent now (after waiting up to ``wait_s`` for the reward node);
        the returned call's ``finish()`` waits for its answer."""
        srv = self._types['ComputeReward']
        return self.session.start_service_call(srv, f'{self.ns}/compute_reward',
                                               srv.Request(scene=scene),
                                               timeout_s=self.timeout_s, wait_s=wait_s,
                                               process_alive=self._alive('reward_node'))
