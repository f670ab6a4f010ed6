"""Node processes started by the launch-free graph runner (and the test harness).

Each node runs in its own session (process group) with its output in a log file; `stop()`
sends SIGINT as Ctrl-C would, then SIGTERM, then SIGKILL, so nothing is left behind.
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Callable

#: Signals that stop the runner; during a stop they only hurry it (`StopSignals`).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

#: After the runner's stop signal raised, this long a later one only hurries the stop that
#: the KeyboardInterrupt is on its way to (`StopSignals` normally takes over within
#: milliseconds); after it, or once a stop has begun, a signal raises again, so that a
#: KeyboardInterrupt swallowed somewhere (a ``__del__``) cannot leave the runner deaf.
STOP_START_WINDOW_S = 2.0


class _RunnerSignalState:
    """What a stop signal does now, switched by single attribute stores, never by swapping
    handlers (three ``signal.signal`` calls, which a signal can land in the middle of).
    Plain attributes, no locks: a signal handler that waited on a lock the interrupted
    main thread holds would deadlock it."""

    raised_at: float | None = None  # monotonic time the last stop signal raised
    early_hurry = False  # a signal came within the window, before `StopSignals`
    held: list[int] | None = None  # signals kept for the end of `stop_signals_deferred`
    stop: StopSignals | None = None  # the stop under way: a signal hurries it


def install_runner_signals() -> None:
    """The runner's SIGINT / SIGTERM / SIGHUP handler (main thread), `_on_stop_signal`:
    a signal raises KeyboardInterrupt, which starts the stop. One that lands within
    `STOP_START_WINDOW_S` after that, before `StopSignals` holds the signals (in an
    ``except`` or a ``finally`` on the way there), is not raised into the start of the
    stop, which it would skip, leaving the nodes running: it is kept, and the stop is
    hurried as by a signal during it. `StopSignals` and `stop_signals_deferred` then only
    switch its state."""
    _RunnerSignalState.raised_at = None
    _RunnerSignalState.early_hurry = False
    _RunnerSignalState.held = None
    _RunnerSignalState.stop = None
    for sig in STOP_SIGNALS:
        signal.signal(sig, _on_stop_signal)


def _on_stop_signal(signum, _frame) -> None:
    """The one handler of the stop signals: hurrying the stop under way (`StopSignals`),
    held inside `stop_signals_deferred`, else raising KeyboardInterrupt (once within the
    window). No print here: a handler may run inside the main thread's print."""
    stop = _RunnerSignalState.stop
    if stop is not None:
        stop._hurried = True
        return
    held = _RunnerSignalState.held
    if held is not None:
        held.append(signum)
        return
    now = time.monotonic()
    raised_at = _RunnerSignalState.raised_at
    if raised_at is not None and now - raised_at < STOP_START_WINDOW_S:
        _RunnerSignalState.early_hurry = True
        return
    _RunnerSignalState.raised_at = now
    raise KeyboardInterrupt(f'signal {signum}')


def _take_stop_signals() -> dict:
    """Make `_on_stop_signal` the handler of the stop signals where it is not (outside the
    runner: a test, a Graph used in-process); the handlers it replaced. Under the
    runner's handlers nothing is swapped."""
    saved = {}
    try:
        for sig in STOP_SIGNALS:
            if signal.getsignal(sig) is not _on_stop_signal:
                saved[sig] = signal.signal(sig, _on_stop_signal)
    except BaseException:  # a signal to a handler not swapped yet: undo, and raise it
        _give_back(saved)
        raise
    return saved


def _give_back(saved: dict) -> None:
    """Put the handlers of ``saved`` back, every one of them: an exception from a handler
    already given back (a Ctrl-C right after SIGINT's, a test's timeout alarm) waits until
    the rest are back, else the others would stay on `_on_stop_signal`."""
    interrupted = None
    for sig, handler in saved.items():
        while True:
            try:
                signal.signal(sig, handler)
                break
            except BaseException as err:  # the first is raised below
                interrupted = interrupted or err
    if interrupted is not None:
        raise interrupted


def hurry_the_next_stop() -> None:
    """The next `StopSignals` starts hurried, as after a second signal (for a stop begun
    again because a signal interrupted its start)."""
    _RunnerSignalState.early_hurry = True


def _on_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


class StopSignals:
    """While a graph stops, SIGINT / SIGTERM / SIGHUP no longer raise KeyboardInterrupt
    (which would end the stop half-way and leave nodes running): they set `hurried`, and
    the waits that take ``hurry=stop_signals.hurried`` end at once. Only the main thread
    can handle signals; elsewhere this does nothing. A runner signal that came just
    before (`install_runner_signals`) starts it hurried; after it, signals raise again.
    """

    def __init__(self) -> None:
        self._hurried = False  # a plain flag: set in a signal handler (no lock)
        self._saved: dict = {}
        self._outer: StopSignals | None = None
        self._entered = False

    def hurried(self) -> bool:
        return self._hurried

    def __enter__(self) -> 'StopSignals':
        if not _on_main_thread():
            return self
        if self._entered:
            raise RuntimeError('StopSignals is entered once at a time')
        self._outer = _RunnerSignalState.stop
        _RunnerSignalState.stop = self  # one store: from here a signal hurries this stop
        try:
            self._entered = True
            self._saved = _take_stop_signals()
            if _RunnerSignalState.early_hurry:  # a second signal came before this
                self._hurried = True
            # The stop has begun: the runner's next signal (after it) raises again.
            _RunnerSignalState.raised_at = None
            _RunnerSignalState.early_hurry = False
        except BaseException:  # a signal to a handler not yet taken (outside the runner)
            _RunnerSignalState.stop = self._outer
            self._entered = False
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._entered:
            return
        self._entered = False
        try:
            _give_back(self._saved)
        finally:
            self._saved = {}
            _RunnerSignalState.stop = self._outer


@contextlib.contextmanager
def stop_signals_deferred():
    """A stop signal (SIGINT / SIGTERM / SIGHUP) that lands inside the block is held and
    delivered, in order, as the block ends: for a step a KeyboardInterrupt must not cut
    in half, such as a node started but not yet recorded, which no stop would then reach.
    Only the main thread can handle signals; elsewhere this does nothing."""
    if not _on_main_thread():
        yield
        return
    outer = _RunnerSignalState.held
    held = [] if outer is None else outer  # nested: the outermost block delivers
    _RunnerSignalState.held = held  # one store: from here a signal is held
    try:
        saved = _take_stop_signals()
    except BaseException:
        _RunnerSignalState.held = outer
        raise
    try:
        yield
    finally:
        try:
            _give_back(saved)
        finally:
            _RunnerSignalState.held = outer
        if outer is None:
            _deliver(held)


def _deliver(signums: list[int]) -> None:
    """Raise each held signal now, in order, so that a second one still hurries the stop
    the first one starts; then the first exception a handler raised."""
    first_error = None
    for signum in signums:
        try:
            signal.raise_signal(signum)  # its handler runs before this returns
        except BaseException as err:  # the first is raised below
            first_error = first_error or err
    if first_error is not None:
        raise first_error


def _wait(popen: subprocess.Popen, timeout_s: float, hurry: Callable[[], bool] | None) -> None:
    """Wait for ``popen`` up to ``timeout_s``, or until ``hurry()`` turns true."""
    deadline = time.monotonic() + timeout_s
    while popen.poll() is None:
        remaining = deadline - time.monotonic()
        if remaining <= 0.0 or (hurry is not None and hurry()):
            return
        try:
            popen.wait(min(remaining, 0.1))
        except subprocess.TimeoutExpired:
            pass


def node_command(package: str, executable: str, *args: str, params=()) -> list[str]:
    """The command that runs a node as ``ros2 run`` would (``ocm_bringup.cli run``), with
    ``args`` after the executable and each of ``params`` ('name:=value') as ``-p``."""
    ros_args = ['--ros-args', *[a for p in params for a in ('-p', p)]] if params else []
    return [sys.executable, '-m', 'ocm_bringup.cli', 'run', package, executable, *args,
            *ros_args]


class NodeProcess:
    """One child process in its own session (process group), with its output in a file."""

    def __init__(self, cmd: list[str], env: dict[str, str], log_path: Path,
                 append: bool = False) -> None:
        self.cmd = cmd
        self.env = env
        self.log_path = log_path
        # A restarted node appends to its log: the output of the run that died stays.
        self._log = open(log_path, 'ab' if append else 'wb')
        self.popen = subprocess.Popen(cmd, env=env, stdout=self._log,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors='replace')

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def restarted(self) -> 'NodeProcess':
        """A new process with the same command, environment and log (appended)."""
        if not self._log.closed:
            self._log.close()
        return NodeProcess(self.cmd, self.env, self.log_path, append=True)

    def stop(self, grace_s: float = 10.0,
             hurry: Callable[[], bool] | None = None) -> int | None:
        """SIGINT (as Ctrl-C), then SIGTERM, then SIGKILL to the whole group. The SIGINT
        grace ends early once ``hurry()`` is true."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0),
                            (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            self.signal(sig)
            _wait(self.popen, wait_s, hurry if sig == signal.SIGINT else None)
        # Reap anything left in the group (a node's own children).
        self.signal(signal.SIGKILL)
        if not self._log.closed:
            self._log.close()
        return self.popen.returncode


def stop_all(processes: list[NodeProcess], grace_s: float = 10.0,
             hurry: Callable[[], bool] | None = None) -> None:
    """Stop several processes at once: SIGINT to all, then SIGTERM, then SIGKILL to the
    ones still running, so a graph stops in one grace period, not one per node. The
    SIGINT grace ends early once ``hurry()`` is true."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0),
                        (signal.SIGKILL, 3.0)):
        running = [p for p in processes if p.alive()]
        for process in running:
            process.signal(sig)
        deadline = time.monotonic() + wait_s
        for process in running:
            _wait(process.popen, max(0.0, deadline - time.monotonic()),
                  hurry if sig == signal.SIGINT else None)
    for process in processes:
        process.stop(grace_s=0.0)  # reaps the groups and closes the logs
