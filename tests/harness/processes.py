"""Start node processes for a test and always stop them, leaving nothing behind.

Every process gets the marker OCM_TEST_PROCESS=<token> in its environment; children
inherit it, so `find_marked_processes(token)` finds grandchildren too.
"""
from __future__ import annotations

import os
from pathlib import Path
import signal
import subprocess
import threading
import time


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


def find_marked_processes(token: str) -> list[int]:
    """Pids of live processes whose environment carries OCM_TEST_PROCESS=token."""
    marker = f'OCM_TEST_PROCESS={token}'.encode()
    found = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            with open(f'/proc/{entry}/environ', 'rb') as f:
                environ = f.read().split(b'\0')
            with open(f'/proc/{entry}/stat', 'rb') as f:
                state = f.read().rsplit(b')', 1)[1].split()[0]
        except OSError:
            continue
        if marker in environ and state != b'Z':
            found.append(int(entry))
    return found


def wait_until(predicate, timeout_s: float, period_s: float = 0.05) -> bool:
    """True as soon as predicate() holds, False after timeout_s (waits on an Event)."""
    tick = threading.Event()
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        tick.wait(period_s)
    return True
