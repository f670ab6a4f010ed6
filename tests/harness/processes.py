"""Start node processes for a test and always stop them, leaving nothing behind.

Every process gets the marker OCM_TEST_PROCESS=<token> in its environment; children
inherit it, so `find_marked_processes(token)` finds grandchildren too.
"""
from __future__ import annotations

import os
import signal
import time

from ocm_bringup.processes import NodeProcess  # noqa: F401 - re-exported for the tests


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
    """Poll predicate() every period_s: True once it holds, False after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(period_s)
    return True


def kill_leftovers(token: str, timeout_s: float) -> list[int]:
    """The processes marked with ``token`` still running after ``timeout_s``, SIGKILLed
    (so that a failing test leaves nothing running on the machine); their pids."""
    if wait_until(lambda: not find_marked_processes(token), timeout_s):
        return []
    leaked = find_marked_processes(token)
    for pid in leaked:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return leaked


def wait_for_service(session, srv_type, name: str, timeout_s: float = 60.0) -> None:
    """Assert that service ``name`` comes up within ``timeout_s`` (a node is ready)."""
    client = session.node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout_s), f'{name} never came up'
    finally:
        session.node.destroy_client(client)
