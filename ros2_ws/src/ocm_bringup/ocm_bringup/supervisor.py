"""Restart policy and bookkeeping of the graph runner's node supervision (ROS-free).

`Supervisor` decides, for every node of a graph, what happens when its process ends: a
node that *finishes* (the learner, exit code 0) ends the run; a node that dies is
restarted after a backoff (``backoff_initial_s * backoff_factor ** k``, at most
``backoff_max_s``), at most ``max_restarts`` times within ``window_s``; a node that exits
with a *fatal* code (2: bad parameters, the same start would fail again) or dies too
often fails the run. It owns no process: the caller reports starts and exits and asks
which restarts are due (`ocm_bringup.graph.Graph` is the thin wrapper over processes),
so the policy is tested here without ROS or processes (tests/learner/test_supervisor.py).

    supervisor = Supervisor(['sim_node', 'learner_node'], finishing={'learner_node'})
    supervisor.started('sim_node')
    decision = supervisor.exited('sim_node', -9)     # Decision(RESTART, delay_s=3.0, ...)
    for name in supervisor.due():                     # after the delay
        start(name); supervisor.started(name)
"""
from __future__ import annotations

from dataclasses import dataclass, field
import enum
import signal
import time
from typing import Callable, Iterable


@dataclass(frozen=True)
class RestartPolicy:
    """How often and how soon a dead node is started again."""

    max_restarts: int = 5
    """Restarts allowed per node within ``window_s``; one more dies: the run fails."""
    window_s: float = 300.0
    """Sliding window (s) over which restarts are counted."""
    backoff_initial_s: float = 3.0
    """Delay before the first restart of a node (s). Longer than the DDS participant
    lease (2 s, config/fastdds_localhost.xml): the dead node must leave the ROS graph
    before its successor joins under the same names, or a client waiting on the dead one
    sees the server "still there" and waits out its whole timeout for an answer that the
    new server never got."""
    backoff_factor: float = 2.0
    """Each further restart within the window waits this much longer."""
    backoff_max_s: float = 10.0
    """Longest delay before a restart (s)."""
    fatal_exit_codes: tuple = (2,)
    """Exit codes that a restart would only repeat (bad parameters): never restarted."""

    def __post_init__(self) -> None:
        if self.max_restarts < 0:
            raise ValueError(f'max_restarts must be >= 0, got {self.max_restarts}')
        if not self.window_s > 0.0:
            raise ValueError(f'window_s must be positive, got {self.window_s}')
        if not 0.0 <= self.backoff_initial_s <= self.backoff_max_s:
            raise ValueError('need 0 <= backoff_initial_s <= backoff_max_s, got '
                             f'{self.backoff_initial_s} and {self.backoff_max_s}')
        if not self.backoff_factor >= 1.0:
            raise ValueError(f'backoff_factor must be >= 1, got {self.backoff_factor}')

    def delay_s(self, recent_restarts: int) -> float:
        """Backoff before the restart that follows ``recent_restarts`` restarts."""
        return min(self.backoff_max_s,
                   self.backoff_initial_s * self.backoff_factor ** recent_restarts)


class Verdict(enum.Enum):
    """What the supervisor makes of a process that ended."""

    RESTART = 'restart'
    """Start it again (with the same parameters) after ``Decision.delay_s``."""
    FINISHED = 'finished'
    """A finishing node completed its work: the run is done."""
    GIVE_UP = 'give_up'
    """Fatal exit code or too many restarts: the run fails."""


@dataclass(frozen=True)
class Decision:
    """The verdict on one exit, with the reason in words (for the log)."""

    verdict: Verdict
    delay_s: float = 0.0
    reason: str = ''


@dataclass
class NodeRecord:
    """Bookkeeping of one node."""

    name: str
    running: bool = False
    starts: int = 0
    """Processes started for this node (the first start included)."""
    restart_times: list = field(default_factory=list)
    """Clock times of the restarts (for the sliding window)."""
    exit_codes: list = field(default_factory=list)
    restart_at: float | None = None
    """Clock time at which a pending restart is due; None when none is pending."""

    @property
    def restarts(self) -> int:
        return max(0, self.starts - 1)


def describe_exit(code: int | None) -> str:
    """'exit 1', 'killed by SIGKILL', ... for a Popen return code."""
    if code is None:
        return 'still running'
    if code < 0:
        try:
            return f'killed by {signal.Signals(-code).name}'
        except ValueError:
            return f'killed by signal {-code}'
    return f'exit {code}'


class Supervisor:
    """Restart decisions and bookkeeping for a set of named nodes (see module doc).

    Args:
        names: the supervised nodes.
        policy: the restart policy.
        finishing: nodes whose exit with code 0 means their work is done (the learner).
        clock: monotonic time source in seconds (injectable for tests).
        log: ``log(text)`` for every decision.
    """

    def __init__(self, names: Iterable[str], policy: RestartPolicy | None = None,
                 finishing: Iterable[str] = (), clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] = lambda _text: None) -> None:
        self.policy = policy or RestartPolicy()
        self.records = {name: NodeRecord(name) for name in names}
        unknown = set(finishing) - set(self.records)
        if unknown:
            raise ValueError(f'finishing nodes {sorted(unknown)} are not supervised')
        self.finishing = frozenset(finishing)
        self.clock = clock
        self.log = log
        self.failure: str | None = None
        """Why the run failed (the first GIVE_UP), None while it has not."""
        self.finished: str | None = None
        """The finishing node that completed, None while none has."""

    def record(self, name: str) -> NodeRecord:
        try:
            return self.records[name]
        except KeyError:
            raise KeyError(f'{name!r} is not supervised') from None

    def started(self, name: str) -> None:
        """A process of ``name`` was started (first start or restart)."""
        record = self.record(name)
        if record.starts:
            record.restart_times.append(self.clock())
        record.starts += 1
        record.running = True
        record.restart_at = None

    def recent_restarts(self, name: str) -> int:
        """Restarts of ``name`` within the policy's window before now."""
        now = self.clock()
        return sum(1 for t in self.record(name).restart_times
                   if now - t <= self.policy.window_s)

    def exited(self, name: str, code: int | None) -> Decision:
        """The process of ``name`` ended with ``code`` (Popen convention: -N = signal N)."""
        record = self.record(name)
        record.running = False
        record.exit_codes.append(code)
        how = describe_exit(code)
        if name in self.finishing and code == 0:
            self.finished = name
            decision = Decision(Verdict.FINISHED, reason=f'{name} finished its work')
        elif code in self.policy.fatal_exit_codes:
            decision = Decision(Verdict.GIVE_UP, reason=f'{name} stopped ({how}): its '
                                'parameters are refused, a restart would fail the same way')
        elif self.recent_restarts(name) >= self.policy.max_restarts:
            decision = Decision(Verdict.GIVE_UP, reason=(
                f'{name} died ({how}) after {self.policy.max_restarts} restarts within '
                f'{self.policy.window_s:.0f} s: giving up'))
        else:
            delay = self.policy.delay_s(self.recent_restarts(name))
            record.restart_at = self.clock() + delay
            decision = Decision(Verdict.RESTART, delay, (
                f'{name} died ({how}); restart {self.recent_restarts(name) + 1}/'
                f'{self.policy.max_restarts} in {delay:.1f} s'))
        if decision.verdict is Verdict.GIVE_UP and self.failure is None:
            self.failure = decision.reason
        self.log(decision.reason)
        return decision

    def due(self) -> list[str]:
        """Nodes whose pending restart is due now (in the order they were named)."""
        now = self.clock()
        return [r.name for r in self.records.values()
                if r.restart_at is not None and r.restart_at <= now]

    def pending(self) -> list[str]:
        """Nodes waiting for a restart (due or not)."""
        return [r.name for r in self.records.values() if r.restart_at is not None]

    @property
    def done(self) -> bool:
        """The run is over: finished or failed."""
        return self.finished is not None or self.failure is not None

    def summary(self) -> str:
        """One line: restarts per node (only nodes that were restarted)."""
        restarted = [f'{r.name} x{r.restarts}' for r in self.records.values() if r.restarts]
        return 'restarts: ' + (', '.join(restarted) if restarted else 'none')
