"""The graph runner's restart policy (ocm_bringup.supervisor), without ROS or processes."""
from __future__ import annotations

import signal

import pytest

from ocm_bringup.supervisor import describe_exit, RestartPolicy, Supervisor, Verdict


class Clock:
    """A settable monotonic clock."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _supervisor(policy=None, log=None):
    clock = Clock()
    sup = Supervisor(['sim_node', 'skill_server', 'learner_node'], policy,
                     finishing=['learner_node'], clock=clock,
                     log=log if log is not None else (lambda _t: None))
    for name in sup.records:
        sup.started(name)
    return sup, clock


def test_a_killed_node_is_restarted_after_the_backoff_not_before():
    sup, clock = _supervisor(RestartPolicy(backoff_initial_s=0.5))
    decision = sup.exited('sim_node', -signal.SIGKILL)
    assert decision.verdict is Verdict.RESTART and decision.delay_s == 0.5
    assert 'sim_node died (killed by SIGKILL)' in decision.reason
    assert sup.due() == [] and sup.pending() == ['sim_node']
    clock.now += 0.49
    assert sup.due() == []
    clock.now += 0.02
    assert sup.due() == ['sim_node']
    sup.started('sim_node')
    assert sup.due() == [] and sup.pending() == []
    assert sup.records['sim_node'].restarts == 1 and not sup.done


def test_backoff_grows_by_the_factor_up_to_the_cap():
    policy = RestartPolicy(max_restarts=10, backoff_initial_s=0.5, backoff_factor=2.0,
                           backoff_max_s=3.0)
    sup, clock = _supervisor(policy)
    delays = []
    for _ in range(5):
        decision = sup.exited('skill_server', 1)
        delays.append(decision.delay_s)
        clock.now += decision.delay_s
        assert sup.due() == ['skill_server']
        sup.started('skill_server')
    assert delays == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_too_many_restarts_within_the_window_fail_the_run():
    logged = []
    sup, clock = _supervisor(RestartPolicy(max_restarts=2, window_s=60.0,
                                           backoff_initial_s=0.0), log=logged.append)
    for _ in range(2):
        assert sup.exited('sim_node', -9).verdict is Verdict.RESTART
        sup.started('sim_node')
    decision = sup.exited('sim_node', -9)
    assert decision.verdict is Verdict.GIVE_UP
    assert sup.failure == decision.reason and 'after 2 restarts' in sup.failure
    assert sup.done and sup.due() == []
    assert logged[-1] == decision.reason and len(logged) == 3


def test_restarts_outside_the_window_are_forgotten():
    sup, clock = _supervisor(RestartPolicy(max_restarts=1, window_s=60.0,
                                           backoff_initial_s=1.0))
    assert sup.exited('sim_node', -9).verdict is Verdict.RESTART
    clock.now += 1.0
    sup.started('sim_node')
    clock.now += 61.0  # the restart is out of the window: counts from zero again
    decision = sup.exited('sim_node', -9)
    assert decision.verdict is Verdict.RESTART and decision.delay_s == 1.0
    assert sup.records['sim_node'].restarts == 1  # bookkeeping keeps the total


def test_the_learner_finishing_ends_the_run_and_nothing_else_does():
    sup, _clock = _supervisor()
    # Another node exiting with 0 (e.g. stopped from outside) is a death, not an end.
    assert sup.exited('skill_server', 0).verdict is Verdict.RESTART
    assert sup.finished is None
    decision = sup.exited('learner_node', 0)
    assert decision.verdict is Verdict.FINISHED and sup.finished == 'learner_node'
    assert sup.done and sup.failure is None


def test_a_killed_learner_is_restarted_to_resume():
    sup, _clock = _supervisor()
    for code in (-signal.SIGKILL, 1):  # killed, or failed because a peer restarted
        decision = sup.exited('learner_node', code)
        assert decision.verdict is Verdict.RESTART, code
        sup.started('learner_node')
    assert not sup.done


def test_bad_parameters_are_not_retried():
    sup, _clock = _supervisor()
    decision = sup.exited('skill_server', 2)
    assert decision.verdict is Verdict.GIVE_UP and 'parameters are refused' in decision.reason
    assert sup.pending() == [] and sup.failure


def test_unknown_nodes_and_bad_policies_are_refused():
    sup, _clock = _supervisor()
    with pytest.raises(KeyError, match='not supervised'):
        sup.exited('no_such_node', 1)
    with pytest.raises(ValueError, match='not supervised'):
        Supervisor(['a'], finishing=['b'])
    with pytest.raises(ValueError, match='max_restarts'):
        RestartPolicy(max_restarts=-1)
    with pytest.raises(ValueError, match='backoff'):
        RestartPolicy(backoff_initial_s=5.0, backoff_max_s=1.0)
    with pytest.raises(ValueError, match='backoff_factor'):
        RestartPolicy(backoff_factor=0.5)


def test_summary_and_exit_descriptions():
    sup, _clock = _supervisor(RestartPolicy(backoff_initial_s=0.0))
    assert sup.summary() == 'restarts: none'
    sup.exited('sim_node', -9)
    sup.started('sim_node')
    assert sup.summary() == 'restarts: sim_node x1'
    assert describe_exit(-signal.SIGTERM) == 'killed by SIGTERM'
    assert describe_exit(3) == 'exit 3' and describe_exit(None) == 'still running'


def test_the_first_restart_waits_until_the_dead_node_has_left_the_dds_graph():
    """Regression: with a 0.5 s backoff a restarted reward node rejoined within the 2 s
    DDS lease of the killed one, and the learner's call to the dead server waited its
    whole 120 s timeout (the server never left the graph, so no client noticed)."""
    import xml.etree.ElementTree as ET

    from ocm_bringup.dds import loopback_profile

    lease = ET.parse(loopback_profile()).find('.//{*}leaseDuration')
    lease_s = float(lease.findtext('{*}sec', '0')) + float(lease.findtext('{*}nanosec', '0')) / 1e9
    assert RestartPolicy().delay_s(0) >= lease_s + 0.5
