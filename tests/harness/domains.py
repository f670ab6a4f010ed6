"""Allocate a ROS_DOMAIN_ID that no other test (of this or a concurrent run) is using.

Each test holds an flock on /tmp/ocm-ros-domains/<id>.lock for as long as it uses the
domain, so two pytest runs on one machine never share a domain.
"""
from __future__ import annotations

import fcntl
import os
import random

LOCK_DIR = '/tmp/ocm-ros-domains'
# Fast DDS maps domain d to UDP ports 7400 + 250 d + ...; on Linux, ids up to 101 stay
# clear of the ephemeral port range.
DOMAIN_RANGE = range(1, 102)


class DomainLease:
    """An exclusive claim on one DDS domain id; release() or use as a context manager."""

    def __init__(self, domain_id: int, fd: int) -> None:
        self.domain_id = domain_id
        self._fd = fd

    def release(self) -> None:
        if self._fd >= 0:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> 'DomainLease':
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def lease_domain(rng: random.Random | None = None) -> DomainLease:
    """Claim a free domain id, starting from a random one so runs spread out."""
    os.makedirs(LOCK_DIR, exist_ok=True)
    ids = list(DOMAIN_RANGE)
    start = (rng or random.SystemRandom()).randrange(len(ids))
    for domain_id in ids[start:] + ids[:start]:
        fd = os.open(os.path.join(LOCK_DIR, f'{domain_id}.lock'), os.O_CREAT | os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return DomainLease(domain_id, fd)
    raise RuntimeError('no free ROS_DOMAIN_ID in 1..101')
