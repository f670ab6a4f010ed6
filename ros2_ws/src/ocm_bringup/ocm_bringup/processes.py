"""Node processes started by the launch-free graph runner (and the test harness).

Each node runs in its own session (process group) with its output in a log file; `stop()`
sends SIGINT as Ctrl-C would, then SIGTERM, then SIGKILL, so nothing is left behind.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import time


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

    def stop(self, grace_s: float = 10.0) -> int | None:
        """SIGINT (as Ctrl-C), then SIGTERM, then SIGKILL to the whole group."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0),
                            (signal.SIGKILL, 3.0)):
            if not self.alive():
                break
            self.signal(sig)
            try:
                self.popen.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
        # Reap anything left in the group (a node's own children).
        self.signal(signal.SIGKILL)
        if not self._log.closed:
            self._log.close()
        return self.popen.returncode


def stop_all(processes: list[NodeProcess], grace_s: float = 10.0) -> None:
    """Stop several processes at once: SIGINT to all, then SIGTERM, then SIGKILL to the
    ones still running, so a graph stops in one grace period, not one per node."""
    for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 3.0),
                        (signal.SIGKILL, 3.0)):
        running = [p for p in processes if p.alive()]
        for process in running:
            process.signal(sig)
        deadline = time.monotonic() + wait_s
        for process in running:
            try:
                process.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for process in processes:
        process.stop(grace_s=0.0)  # reaps the groups and closes the logs
