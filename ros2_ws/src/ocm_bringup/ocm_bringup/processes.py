"""Node processes started by the launch-free graph runner (and the test harness).

Each node runs in its own session (process group) with its output in a log file; `stop()`
sends SIGINT as Ctrl-C would, then SIGTERM, then SIGKILL, so nothing is left behind.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess


class NodeProcess:
    """One child process in its own session (process group), with its output in a file."""

    def __init__(self, cmd: list[str], env: dict[str, str], log_path: Path) -> None:
        self.cmd = cmd
        self.env = env
        self.log_path = log_path
        self._log = open(log_path, 'wb')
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
