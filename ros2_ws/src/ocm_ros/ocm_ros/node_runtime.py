"""What the ocm nodes run on: their main loops, their shutdown order, the per-goal
cancel flag, a stop request that signal handlers may set, ResetWorld's seed rule and the
logging guard.

``run_node(make_node, name)`` is the whole ``main()`` of a node that serves actions (the
skill server, the sim node):
- rclpy's own signal handlers are off: they would shut the context down inside the
  signal, under callbacks still running, so the result of the goal in flight would never
  be sent and rclpy's handling of other requests would fail on invalid handles. SIGINT and
  SIGTERM end the spin instead, and the context goes down last;
- a bad parameter or task at start (ValueError, FileNotFoundError, ParameterException)
  prints ``<name>: <reason>`` and exits with code 2, without a traceback;
- one failed callback is logged and ends nothing;
- on the way out: cancel the goal in flight and spin on until it is answered (the client
  hears CANCELED), let the node close what it owns once no callback can touch it, let
  every dispatched callback return, then destroy the node and shut the context down.

``run_node(..., inline=predicate)`` runs the callbacks of the entities the predicate
accepts (the quick ones: an action server's goal, cancel and result requests, parameter
services) in the spin thread itself, and hands only the others (a skill, a reset, a task
such as an action's execute callback) to the thread pool (`quick_inline_executor`): each
hand-off costs the spin thread two more wake-ups, each rebuilding the wait set in Python
(0.2 ms for the skill server's 9 services and 5 waitables), and a thread switch
(``bench/profile_skill_server.py``).

``run_spinning_node(make_node, name)`` is the ``main()`` of a node with short callbacks
only (the reward node, the perception node).

The node passed to ``run_node`` offers ``request_stop()`` (no new work, cancel the
running one), ``idle`` (no callback of its own runs), ``stop()`` and ``wait_idle()``.
"""
from __future__ import annotations

import contextlib
import functools
import signal
import sys
import threading
import time
import traceback
from typing import Callable

from ocm_core.backend import CancelFlag
from ocm_core.limits import clip_message, clip_text, MAX_SEED

#: Seconds the shutdown waits for callbacks to return.
STOP_TIMEOUT_S = 1.0
#: How often the spin loop looks for a received signal (s).
SIGNAL_POLL_S = 0.1
#: Spin this long after the last callback so that rclpy sends the answers it queued (s).
SEND_FLUSH_S = 0.1


def log_at(logger, severity, text: str) -> None:
    """Log ``text`` as ``logger.log(text, severity)`` does, without its cost.

    rclpy's ``log`` finds its caller with ``inspect`` (five ``getframeinfo`` calls, file
    system look-ups included): about 0.4 ms per line, which a log line per skill pays per
    call. This takes the caller's frame directly and hands the line to the same C
    function (same logger, severity, text and caller fields: the console, the log file
    and /rosout get the same line). No logging filters (once, throttle, skip_first).
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.logging import LoggingSeverity

    if not logger.is_enabled_for(severity):
        return
    frame = sys._getframe(1)
    _rclpy.rclpy_logging_rcutils_log(LoggingSeverity(severity), logger.name, text,
                                     frame.f_code.co_name, frame.f_code.co_filename,
                                     frame.f_lineno)


def loggable(text: str) -> str:
    """``text`` as the logger takes it: a traceback quotes an exception as is, and text
    that is not UTF-8 (a lone surrogate) would make the logger itself raise."""
    return text.encode('utf-8', 'backslashreplace').decode('utf-8')


def failure_text(what: str, err: BaseException) -> str:
    """The log line of an unexpected exception: what raised, its type and message, and
    the last frames of the traceback being handled (call it inside ``except``)."""
    return loggable(f'{what} raised {type(err).__name__}: {clip_text(err, 200)}\n'
                    f'{traceback.format_exc(limit=8)[-4000:]}')


def log_failure(node, what: str, err: BaseException) -> None:
    """Log `failure_text` on ``node``, unless its context is already down (the exception
    then comes from the shutdown, and nobody reads the log line)."""
    if node.context.ok():
        node.get_logger().error(failure_text(what, err))


def finish_goal(node, goal_handle, result, canceled_code: int, what: str,
                stopping: threading.Event) -> None:
    """Give an action goal its final state from its ``result``: canceled when it stopped
    (``result.error_code == canceled_code``) on a cancel request, succeeded on
    ``result.success``, aborted otherwise. A server going down may refuse the state (rclpy
    then aborts the goal itself); that is logged only while ``node`` still runs."""
    try:
        if result.error_code == canceled_code and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif result.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
    except Exception as err:  # noqa: BLE001 - the server may be going down
        if node.context.ok() and not stopping.is_set():
            log_failure(node, f'{what} (goal state)', err)


class CallbackTracker:
    """Counts a node's callbacks that run now, so that its shutdown can wait for them
    (the ``idle`` and ``wait_idle()`` that `run_node` asks of a node)."""

    def __init__(self) -> None:
        self._running = 0
        self._changed = threading.Condition()

    @contextlib.contextmanager
    def tracked(self):
        """Count the callback run inside this block."""
        with self._changed:
            self._running += 1
        try:
            yield
        finally:
            with self._changed:
                self._running -= 1
                self._changed.notify_all()

    @property
    def idle(self) -> bool:
        """True when no tracked callback runs."""
        with self._changed:
            return self._running == 0

    def wait_idle(self, timeout_s: float = STOP_TIMEOUT_S) -> bool:
        """Wait until no tracked callback runs; False after ``timeout_s``."""
        with self._changed:
            return self._changed.wait_for(lambda: self._running == 0, timeout_s)


class GoalCancel(CancelFlag):
    """The cancel flag of one request: set by a cancel of *this* goal or by a shutdown.

    The goal handle is the record of a cancel request (its status is CANCELING), so a
    cancel that arrives before the work starts is seen when it starts, and a cancel of
    another goal is never seen here. Once set it stays set.
    """

    def __init__(self, stopping: threading.Event, goal_handle=None) -> None:
        super().__init__()
        self._stopping = stopping
        self._goal_handle = goal_handle

    @property
    def is_set(self) -> bool:
        if not self._set:
            if self._stopping.is_set() or (self._goal_handle is not None
                                           and self._goal_handle.is_cancel_requested):
                self._set = True
        return self._set


class StopRequest:
    """A stop request that a signal handler may set, with `threading.Event`'s reading side.

    `threading.Event.set` takes the event's lock. A handler runs in the main thread
    between two bytecodes, so one that lands while the main thread holds that lock (in
    the lines of `Event.wait` around its sleep) waits for itself: the process hangs, and
    a second signal's handler hangs the same way. Here the flag is a plain attribute (a
    bool store is atomic in CPython) and `wait` polls it.
    """

    #: How often `wait` looks at the flag (the stop waits at most this much longer).
    POLL_S = 0.02

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        """Ask for the stop; safe inside a signal handler."""
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout_s: float) -> bool:
        """Sleep until the stop is asked for or ``timeout_s`` passed; True if asked."""
        deadline = time.monotonic() + timeout_s
        while not self._set:
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            time.sleep(min(self.POLL_S, left))
        return self._set


def reset_seed(requested: int, previous: int) -> tuple[int | None, str]:
    """ResetWorld's seed rule, the same for every node that resets a world.

    A seed in [0, MAX_SEED] is used as it is; -1 means the previous seed + 1, wrapping to
    0 after MAX_SEED instead of overflowing the int64 field. Returns ``(seed, '')`` or
    ``(None, reason)`` for anything else.
    """
    if not -1 <= requested <= MAX_SEED:
        return None, (f'seed must lie in [-1, {MAX_SEED}] (-1: the previous seed + 1), got '
                      f'{requested}')
    if requested == -1:
        return (0 if previous >= MAX_SEED else previous + 1), ''
    return requested, ''


def wait_for_dispatched_callbacks(executor, timeout_s: float = STOP_TIMEOUT_S) -> bool:
    """Wait until every callback the executor has handed to its threads has returned.

    rclpy 7.1's ``Executor.shutdown(timeout_sec)`` does not wait for them (it tests its
    shutdown flag right after setting it), and destroying the node under rclpy's own
    handling of a goal request makes that handling fail on a destroyed handle. The
    MultiThreadedExecutor keeps the tasks it gave its thread pool in ``_futures``.
    """
    pending = list(getattr(executor, '_futures', ()))
    deadline = time.monotonic() + timeout_s
    tick = threading.Event()
    while not all(task.done() for task in pending):
        if time.monotonic() > deadline:
            return False
        tick.wait(0.005)
    return True


def spin_until_answered(executor, node, timeout_s: float = STOP_TIMEOUT_S) -> None:
    """Spin on until the node's callbacks have returned and their answers are sent.

    An action result may still be on its way once the execute callback has returned
    (rclpy's ActionServer sends it from a task it creates; `KeptResultsActionServer` from
    the thread that sets it), so the executor runs a little longer than the callback.
    """
    deadline = time.monotonic() + timeout_s
    while not node.idle and time.monotonic() < deadline and executor.context.ok():
        executor.spin_once(timeout_sec=SEND_FLUSH_S)
    flush_until = time.monotonic() + SEND_FLUSH_S
    while time.monotonic() < flush_until and executor.context.ok():
        executor.spin_once(timeout_sec=SEND_FLUSH_S / 4)


def quick_inline_executor(num_threads: int, context=None):
    """A MultiThreadedExecutor that runs quick callbacks in the spin thread.

    Its ``inline`` attribute, ``inline(entity) -> bool``, says whether an entity's
    callbacks are quick (never wait for long); they run at once in the spin thread, as a
    SingleThreadedExecutor runs them. Every other callback, and every task
    (``create_task``, e.g. an action's execute callback, which has no entity), goes to
    the thread pool as before, so a long one never holds up the quick ones. Until
    ``inline`` is set every callback goes to the pool.
    """
    return _quick_inline_class()(num_threads=num_threads, context=context)


@functools.lru_cache(maxsize=None)
def _quick_inline_class():
    from rclpy.executors import (
        ConditionReachedException,
        ExternalShutdownException,
        MultiThreadedExecutor,
        ShutdownException,
        TimeoutException,
    )

    class QuickInlineExecutor(MultiThreadedExecutor):
        __doc__ = quick_inline_executor.__doc__
        inline: Callable = staticmethod(lambda _entity: False)

        def _spin_once_impl(self, timeout_sec=None, wait_condition=lambda: False) -> None:
            try:
                handler, entity, _node = self.wait_for_ready_callbacks(
                    timeout_sec, None, wait_condition)
            except (ExternalShutdownException, ShutdownException, TimeoutException,
                    ConditionReachedException):
                return  # as MultiThreadedExecutor: run_node checks the context
            if entity is not None and self.inline(entity):
                handler()
                if handler.exception() is not None:
                    raise handler.exception()
                return
            # MultiThreadedExecutor's own hand-off.
            self._executor.submit(handler)
            self._futures.append(handler)
            for future in self._futures[:]:
                if future.done():
                    self._futures.remove(future)
                    future.result()  # raise any exceptions

    return QuickInlineExecutor


def run_node(make_node, name: str, args=None, num_threads: int = 3,
             inline: Callable | None = None) -> None:
    """Create the node with ``make_node()``, spin it on a multi-threaded executor until
    SIGINT or SIGTERM, and stop it in order (module docstring). Exit code 2 for a bad
    parameter at start.

    ``inline(node)`` gives the predicate ``inline(entity)`` of a `quick_inline_executor`
    once the node exists: True for an entity whose callbacks are quick and may run in
    the spin thread. None: every callback goes to the thread pool.
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from ocm_ros.node_config import shutdown_context

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = []  # list.append takes no lock: safe in a signal handler
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda number, _frame: signals.append(number))
    node = None
    executor = (MultiThreadedExecutor(num_threads=num_threads) if inline is None else
                quick_inline_executor(num_threads))
    exit_code = 0
    try:
        node = make_node()
        if inline is not None:
            executor.inline = inline(node)
        executor.add_node(node)
        while not signals and executor.context.ok():
            try:
                executor.spin_once(timeout_sec=SIGNAL_POLL_S)
            except ExternalShutdownException:
                break
            except Exception as err:  # noqa: BLE001 - one failed callback ends no node
                node.get_logger().error(failure_text('a callback', err))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, FileNotFoundError, ParameterException) as err:
        print(f'{name}: {err}', file=sys.stderr)
        exit_code = 2
    finally:
        if node is not None:
            node.request_stop()
            spin_until_answered(executor, node)
            node.stop()
            node.wait_idle()
        wait_for_dispatched_callbacks(executor)
        executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        shutdown_context()
    if exit_code:
        sys.exit(exit_code)


def run_spinning_node(make_node, name: str, args=None) -> None:
    """The ``main()`` of a node with short callbacks only (reward, perception): spin on a
    single-threaded executor until SIGINT or SIGTERM, exit code 0; 2 for bad parameters.

    rclpy.init installs the handlers of both signals: they shut the context down, which
    ends spin(). Every callback is short (bounded inputs), so that happens at once. A
    signal during start-up makes rclpy refuse to create what comes next on the shut-down
    context: that is a stop too, not a failure.
    """
    try:
        _spin_node(make_node, name, args)
    except KeyboardInterrupt:
        # Ctrl-C raises in whatever Python runs next: also inside the except or finally
        # block of _spin_node when the context went down first. The node is stopping.
        pass


def _spin_node(make_node, name: str, args) -> None:
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from ocm_ros.node_config import shutdown_context

    node = None
    initialised = False
    try:
        rclpy.init(args=args)
        initialised = True
        # Before the node: rclpy.spin would create its executor only after the start-up,
        # and fail with a traceback if a SIGTERM had shut the context down meanwhile.
        executor = SingleThreadedExecutor()
        node = make_node()
        executor.add_node(node)
        # After the start-up, an exception is a failed callback (one bad message), not a
        # bad parameter: log it and keep serving, as run_node does.
        while executor.context.ok():
            try:
                executor.spin_once(timeout_sec=SIGNAL_POLL_S)
            except ExternalShutdownException:
                break
            except Exception as err:  # noqa: BLE001 - one failed callback ends no node
                if not executor.context.ok():
                    break
                node.get_logger().error(failure_text('a callback', err))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as err:  # noqa: BLE001 - sorted below; anything else is re-raised
        if initialised and not rclpy.ok():
            pass
        elif not initialised or isinstance(err, (ValueError, FileNotFoundError,
                                                 ParameterException)):
            # Bad parameters or ROS arguments (rclpy.init refused them): say why, no trace.
            print(f'{name}: {clip_message(str(err))}', file=sys.stderr)
            sys.exit(2)
        else:
            raise
    finally:
        if node is not None:
            node.destroy_node()
        shutdown_context()
