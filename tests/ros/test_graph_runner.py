"""`ocm graph`: the whole graph as supervised processes (issue 10, orchestration).

The runner brings the abstract graph up (skill server, reward node, learner node), trains
a few episodes to DONE, survives a node killed with SIGKILL (the supervisor restarts it and
the learner resumes from its checkpoint), and leaves no process behind on Ctrl-C. The
launch file for real ROS installs is compiled and checked to build from the same table.
"""
from __future__ import annotations

import ast
import csv
import os
from pathlib import Path
import py_compile
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from harness.processes import find_marked_processes, kill_leftovers, wait_until

REPO = Path(__file__).resolve().parents[2]
LAUNCH_FILE = REPO / 'docker' / 'launch' / 'ocm_graph.launch.py'
#: Small rollouts: several learner updates (and checkpoints) within a few episodes.
SMALL = ['--set', 'num_steps=16', '--set', 'num_minibatches=2', '--set', 'update_epochs=2',
         '--set', 'critic_epochs=2']


class Runner:
    """``ocm graph ...`` as a child process whose output is collected line by line."""

    def __init__(self, ros_env, args) -> None:
        self.token = ros_env['OCM_TEST_PROCESS']
        self.proc = subprocess.Popen(
            [sys.executable, '-m', 'ocm_bringup.cli', 'graph', *args], env=ros_env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    @property
    def output(self) -> str:
        return '\n'.join(self.lines)

    def wait_for(self, text: str, timeout_s: float) -> None:
        if not wait_until(lambda: any(text in line for line in self.lines), timeout_s,
                          period_s=0.1):
            pytest.fail(f'no {text!r} within {timeout_s} s:\n{self.output[-4000:]}')

    def wait(self, timeout_s: float) -> int:
        try:
            code = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            pytest.fail(f'ocm graph still runs after {timeout_s} s:\n{self.output[-4000:]}')
        self._reader.join(5.0)
        return code

    def close(self) -> None:
        """Stop the runner if it still runs; nothing of it may be left behind."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(40)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        leaked = kill_leftovers(self.token, 15.0)
        assert not leaked, f'ocm graph left processes behind: {leaked}'


@pytest.fixture
def runner(ros_env):
    started: list[Runner] = []

    def _start(*args: str) -> Runner:
        started.append(Runner(ros_env, list(args)))
        return started[-1]

    yield _start
    for run in started:
        run.close()


def _node_pid(token: str, executable: str) -> int | None:
    """Pid of the test's node process running ``executable``."""
    for pid in find_marked_processes(token):
        try:
            with open(f'/proc/{pid}/cmdline', 'rb') as fh:
                argv = [a.decode(errors='replace') for a in fh.read().split(b'\0')]
        except OSError:
            continue
        # ``python -m ocm_bringup.cli run <pkg> <exe>`` execs <prefix>/lib/<pkg>/<exe>.
        # Not the runner itself, whose arguments may name a node (--abstract-world sim_node).
        if 'graph' in argv:
            continue
        if any(a == executable or a.endswith(f'/{executable}') for a in argv):
            return pid
    return None


def _train(runner, tmp_path, backend: str, episodes: int, *extra: str) -> 'Runner':
    """``ocm graph`` training task b on ``backend`` into tmp_path/run (logs: tmp_path/logs),
    with the small PPO settings."""
    return runner('--task', 'b', '--mode', 'train', '--backend', backend, '--episodes',
                  str(episodes), '--run-dir', str(tmp_path / 'run'), '--log-dir',
                  str(tmp_path / 'logs'), *SMALL, *extra)


#: How long a node is frozen (SIGSTOP) before its SIGKILL: long enough for the learner's
#: next request to reach it and wait (a step of the abstract world takes milliseconds, a
#: small PPO update tens), short of the 2 s Fast DDS lease after which it leaves the graph.
FREEZE_BEFORE_KILL_S = 0.5

#: What the learner logs when it noticed that its peers went away: a step lost (the episode
#: is truncated) or a reset that failed (retried with the same seed).
LEARNER_NOTICED = re.compile(r'the step of episode seed \d+ was lost|reset with seed \d+ failed')


def _kill_and_see_restart(run: 'Runner', token: str, node: str, freeze: bool = False) -> int:
    """SIGKILL the test's ``node`` process and wait for the runner to report it dead and
    restarted; returns the killed pid.

    With ``freeze``, SIGSTOP first and SIGKILL `FREEZE_BEFORE_KILL_S` later, so that the
    kill lands while the learner waits on the node. A bare SIGKILL can land in the
    learner's PPO update and the restart finish before its next request, and then nothing
    was lost and a test that looks for the loss in the log failed (CI, stop 17)."""
    pid = _node_pid(token, node)
    assert pid is not None, f'no {node} process'
    if freeze:
        os.kill(pid, signal.SIGSTOP)
        time.sleep(FREEZE_BEFORE_KILL_S)
    os.kill(pid, signal.SIGKILL)
    run.wait_for(f'{node} died (killed by SIGKILL)', 20)
    run.wait_for(f'{node} restarted', 30)
    return pid


def _episodes(run_dir: Path) -> list[int]:
    with open(run_dir / 'metrics.csv', newline='') as fh:
        return [int(row['episode']) for row in csv.DictReader(fh)]


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_runner_trains_over_the_abstract_graph_to_done(runner, tmp_path):
    run_dir = tmp_path / 'run'
    run = runner('--task', 'b', '--mode', 'train', '--backend', 'abstract', '--episodes',
                 '6', '--run-dir', str(run_dir), '--log-dir', str(tmp_path / 'logs'), *SMALL)
    code = run.wait(150)
    assert code == 0, run.output[-4000:]
    out = run.output
    assert 'ocm graph up (skill_server, reward_node, learner_node; task b, abstract' in out
    assert 'sim_node' not in out  # the abstract graph has no sim or perception node
    assert '6/6 episodes' in out and 'restarts: none' in out, out[-3000:]
    assert (run_dir / 'DONE').exists()
    assert _episodes(run_dir) == list(range(1, 7))
    for node in ('skill_server', 'reward_node', 'learner_node'):
        assert (tmp_path / 'logs' / f'{node}.log').stat().st_size > 0, node


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_sigint_to_the_runner_stops_every_node_and_leaves_a_checkpoint(runner, ros_env,
                                                                      tmp_path):
    run_dir = tmp_path / 'run'
    run = runner('--task', 'b', '--mode', 'train', '--backend', 'abstract', '--episodes',
                 '500', '--run-dir', str(run_dir), '--log-dir', str(tmp_path / 'logs'),
                 *SMALL)
    run.wait_for('episodes, success', 120)  # training over the graph is under way
    token = ros_env['OCM_TEST_PROCESS']
    assert len(find_marked_processes(token)) >= 4  # runner + three nodes
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(60) == 130, run.output[-3000:]
    assert wait_until(lambda: not find_marked_processes(token), 10.0), \
        f'left behind: {find_marked_processes(token)}'
    # The learner was stopped first, while its peers answered: it wrote its checkpoint.
    assert (run_dir / 'checkpoints' / 'latest.pt').exists()
    assert not (run_dir / 'DONE').exists()


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_second_ctrl_c_while_the_runner_stops_still_stops_every_node(runner, ros_env,
                                                                       tmp_path):
    """The runner's stop waits for the learner's checkpoint. A second Ctrl-C in that wait
    used to raise out of the stop half-way: the runner exited and left the other nodes
    running. Now it stops at once, and every node goes. (The learner is frozen with
    SIGSTOP here, so that the stop surely waits for it.)"""
    run = _train(runner, tmp_path, 'abstract', 500)
    run.wait_for('episodes, success', 120)
    token = ros_env['OCM_TEST_PROCESS']
    learner = _node_pid(token, 'learner_node')
    assert learner is not None
    os.kill(learner, signal.SIGSTOP)
    run.proc.send_signal(signal.SIGINT)
    # The runner logs this line and then waits (up to 20 s) for the frozen learner.
    run.wait_for('stopping the learner', 30)
    time.sleep(0.5)
    run.proc.send_signal(signal.SIGINT)
    assert run.wait(60) == 130, run.output[-3000:]
    assert 'stopping at once' in run.output, run.output[-3000:]
    assert wait_until(lambda: not find_marked_processes(token), 10.0), \
        f'left behind: {find_marked_processes(token)}'


def _stop_signal_handlers() -> dict:
    from ocm_bringup.processes import STOP_SIGNALS

    return {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}


@pytest.fixture
def runner_signals():
    """The runner's stop-signal handler for the test (`install_runner_signals`); yields
    its handlers. Afterwards the module's state is reset and the handlers of before are
    back, for the tests after this one in the same process."""
    from ocm_bringup.processes import install_runner_signals

    saved = _stop_signal_handlers()
    install_runner_signals()
    yield _stop_signal_handlers()
    install_runner_signals()
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_a_runner_signal_right_after_the_first_hurries_the_stop_and_later_ones_raise(
        runner_signals, monkeypatch):
    """A second signal between the first one's KeyboardInterrupt and the stop that holds
    the signals (`StopSignals`) used to raise again there and skip the stop, leaving every
    node running. Now it is kept, and the stop starts hurried. After the stop, or once the
    window has passed (a KeyboardInterrupt swallowed somewhere), signals raise again."""
    from ocm_bringup import processes
    from ocm_bringup.processes import StopSignals

    with StopSignals() as signals:
        assert not signals.hurried()  # no signal yet
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGTERM)
    signal.raise_signal(signal.SIGINT)  # before the stop: neither raises nor is lost
    with StopSignals() as signals:
        assert signals.hurried()
        signal.raise_signal(signal.SIGINT)  # during the stop: hurries it, as before
    # After the stop the process hears signals again.
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGHUP)
    with StopSignals() as signals:
        assert not signals.hurried()
    # A KeyboardInterrupt that no stop followed: after the window, signals raise again.
    monkeypatch.setattr(processes, 'STOP_START_WINDOW_S', 0.0)
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)


def test_stop_signals_in_a_deferred_block_reach_the_runner_s_handler_as_it_ends(
        runner_signals):
    """`stop_signals_deferred` (around a node's start and its record): nothing raises
    inside, the first signal raises as the block ends, a second right behind it hurries
    the stop that follows, and the handlers of before are back."""
    from ocm_bringup.processes import stop_signals_deferred, StopSignals

    reached = []
    with pytest.raises(KeyboardInterrupt):
        with stop_signals_deferred():
            signal.raise_signal(signal.SIGTERM)
            signal.raise_signal(signal.SIGINT)
            reached.append('the end of the block')
    assert reached == ['the end of the block']
    assert _stop_signal_handlers() == runner_signals
    with StopSignals() as signals:
        assert signals.hurried()  # the second one
    with stop_signals_deferred():
        pass  # no signal: nothing raises
    with pytest.raises(KeyboardInterrupt):  # nested: the outermost block delivers
        with stop_signals_deferred():
            with stop_signals_deferred():
                signal.raise_signal(signal.SIGHUP)
            reached.append('the end of the outer block')
    assert reached[-1] == 'the end of the outer block'
    with stop_signals_deferred():  # a stop inside a deferred block: hurried, not held
        with StopSignals() as signals:
            signal.raise_signal(signal.SIGINT)
            assert signals.hurried()


def test_under_the_runner_s_handler_a_stop_and_a_deferred_block_swap_no_handler(
        runner_signals, monkeypatch):
    """Swapping the three handlers in and out is not atomic: a signal between two of the
    ``signal.signal`` calls reached a handler half-way (a Ctrl-C right after the restore
    of SIGINT raised there, and left SIGTERM and SIGHUP on a handler nobody read: the
    runner deaf to them). Under the runner's handler, `StopSignals` and
    `stop_signals_deferred` only switch its state, with one store each."""
    from ocm_bringup.processes import stop_signals_deferred, StopSignals

    def no_swap(*args):
        raise AssertionError(f"signal.signal{args} under the runner's handler")

    monkeypatch.setattr(signal, 'signal', no_swap)  # undone before runner_signals' end
    with StopSignals() as signals:
        signal.raise_signal(signal.SIGTERM)
        assert signals.hurried()
    with pytest.raises(KeyboardInterrupt):
        with stop_signals_deferred():
            signal.raise_signal(signal.SIGINT)
    with StopSignals() as signals:  # the stop that KeyboardInterrupt starts
        pass
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGHUP)  # after the stop: signals raise again
    monkeypatch.undo()
    assert _stop_signal_handlers() == runner_signals


@pytest.fixture
def handlers_of_before():
    """The stop signals' handlers of a process without the runner's (Ctrl-C raises,
    SIGTERM ends it, SIGHUP ignored); the handlers of before are back afterwards."""
    saved = _stop_signal_handlers()
    before = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL,
              signal.SIGHUP: signal.SIG_IGN}
    for sig, handler in before.items():
        signal.signal(sig, handler)
    yield before
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def test_outside_the_runner_a_stop_gives_the_handlers_of_before_back(handlers_of_before,
                                                                     monkeypatch):
    """A Graph used in-process (no `install_runner_signals`): `StopSignals` and
    `stop_signals_deferred` take the signals for their time and give every handler of
    before back, also when a Ctrl-C lands right after SIGINT's is back (that
    KeyboardInterrupt used to leave SIGTERM and SIGHUP on the stop's handler)."""
    from ocm_bringup.processes import stop_signals_deferred, StopSignals

    with StopSignals() as signals:
        signal.raise_signal(signal.SIGINT)
        assert signals.hurried()
    assert _stop_signal_handlers() == handlers_of_before
    with stop_signals_deferred():
        signal.raise_signal(signal.SIGHUP)  # held, then given to SIG_IGN: ignored
    assert _stop_signal_handlers() == handlers_of_before
    with pytest.raises(KeyboardInterrupt):
        signal.raise_signal(signal.SIGINT)

    real_signal = signal.signal

    def ctrl_c_right_after_sigint_is_back(sig, handler):
        previous = real_signal(sig, handler)
        if sig == signal.SIGINT and handler is signal.default_int_handler:
            monkeypatch.setattr(signal, 'signal', real_signal)  # once
            raise KeyboardInterrupt('a Ctrl-C right after')
        return previous

    with pytest.raises(KeyboardInterrupt, match='right after'):
        with StopSignals():
            monkeypatch.setattr(signal, 'signal', ctrl_c_right_after_sigint_is_back)
    monkeypatch.undo()
    assert _stop_signal_handlers() == handlers_of_before


def _runner_with(patch: str) -> str:
    """A ``python -c`` script that runs the graph runner (``ocm_bringup.graph.main``) after
    ``patch``, which may call ``sigterm_once(line)``: print ``line`` and raise SIGTERM in
    the runner itself, the first time only (its handler runs before it returns)."""
    return ("""
import signal
import subprocess
import sys

from ocm_bringup import graph, processes

_fired = []


def sigterm_once(line):
    if not _fired:
        _fired.append(line)
        print(line, flush=True)
        signal.raise_signal(signal.SIGTERM)
""" + patch + """
sys.exit(graph.main(sys.argv[1:]))
""")


# Runs the graph runner with a SIGTERM raised in the runner as its stop begins, just
# before StopSignals holds the signals (the first time): a stop no signal started, so the
# signal raises, there, in graph_session's finally.
_SIGTERM_AS_THE_STOP_BEGINS = _runner_with("""
_enter = processes.StopSignals.__enter__


def enter(self):
    sigterm_once('SIGTERM as the stop begins')
    return _enter(self)


_stop = graph.Graph.stop


def stop(self, signals=None):
    print(f'the stop begins, hurried: {signals.hurried()}', flush=True)
    return _stop(self, signals)


processes.StopSignals.__enter__ = enter
graph.Graph.stop = stop
""")


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_a_stop_signal_as_a_finished_run_s_stop_begins_does_not_skip_the_stop(ros_env,
                                                                              tmp_path):
    """A training run that ended on its own has no stop signal behind it, so a signal
    just before the stop held the signals raised KeyboardInterrupt in graph_session's
    finally and skipped the stop: the skill server and the reward node outlived the
    runner. Now the stop begins again, once, hurried (the signal asked for a stop)."""
    token = ros_env['OCM_TEST_PROCESS']
    run_dir = tmp_path / 'run'
    try:
        proc = subprocess.run(
            [sys.executable, '-c', _SIGTERM_AS_THE_STOP_BEGINS, 'graph', '--task', 'b',
             '--mode', 'train', '--backend', 'abstract', '--episodes', '6', '--run-dir',
             str(run_dir), '--log-dir', str(tmp_path / 'logs'), *SMALL],
            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            timeout=200, start_new_session=True)
    finally:
        leaked = kill_leftovers(token, 10.0)
    assert 'SIGTERM as the stop begins' in proc.stdout, proc.stdout[-3000:]
    assert 'learner finished' in proc.stdout and (run_dir / 'DONE').exists()
    # Begun again once, hurried as by a signal during it.
    assert proc.stdout.count('the stop begins, hurried') == 1, proc.stdout[-3000:]
    assert 'the stop begins, hurried: True' in proc.stdout, proc.stdout[-3000:]
    assert not leaked, f'graph left processes behind: {leaked}'
    assert proc.returncode == 0, proc.stdout[-3000:]  # the run itself was done


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_killed_nodes_are_restarted_and_the_run_completes(runner, ros_env, tmp_path):
    """SIGKILL the reward node, then the learner: both come back, training resumes from
    the checkpoint and every episode is in metrics.csv exactly once. The learner lives
    through the reward node's death: it truncates the episode and trains on as soon as
    the restarted reward node answers (no wait for its 120 s call timeout)."""
    run_dir = tmp_path / 'run'
    budget = 40
    run = _train(runner, tmp_path, 'abstract', budget)
    token = ros_env['OCM_TEST_PROCESS']
    run.wait_for('episodes, success', 120)
    for node in ('reward_node', 'learner_node'):
        pid = _kill_and_see_restart(run, token, node)
        assert wait_until(lambda n=node, p=pid: _node_pid(token, n) not in (None, p), 30.0)
        if node == 'reward_node':
            learner = _node_pid(token, 'learner_node')
            rows = len(_episodes(run_dir))
            assert wait_until(lambda r=rows: len(_episodes(run_dir)) > r, 30.0), \
                f'training stalled after the reward node restarted:\n{run.output[-3000:]}'
            assert _node_pid(token, 'learner_node') == learner, 'the learner died too'
        # No sleep before the next kill: the rows that grew show training going again,
        # and at 0.2 s an episode a sleep of seconds let a fast machine finish first.
    code = run.wait(200)
    assert code == 0, run.output[-4000:]
    assert (run_dir / 'DONE').exists()
    assert f'{budget}/{budget} episodes' in run.output
    assert _episodes(run_dir) == list(range(1, budget + 1))
    assert 'learner_node x' in run.output and 'reward_node x1' in run.output


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_killed_abstract_sim_node_is_restarted_and_training_completes(runner, ros_env,
                                                                        tmp_path):
    """The abstract graph with the sim node's world (``--abstract-world sim_node``):
    SIGKILL of the sim node while the learner waits on it. The skill server notices
    within seconds (the sim left the graph), the learner truncates the episode whose step
    was lost (or retries the reset that failed), the supervisor restarts the sim node, and
    every episode is in metrics.csv exactly once."""
    run_dir = tmp_path / 'run'
    budget = 60
    run = _train(runner, tmp_path, 'abstract', budget, '--abstract-world', 'sim_node')
    token = ros_env['OCM_TEST_PROCESS']
    run.wait_for('episodes, success', 120)
    assert 'perception_node' in run.output
    learner_log = tmp_path / 'logs' / 'learner_node.log'
    before_kill = learner_log.stat().st_size  # what the learner said before
    _kill_and_see_restart(run, token, 'sim_node', freeze=True)
    code = run.wait(240)
    assert code == 0, run.output[-4000:]
    assert (run_dir / 'DONE').exists()
    assert _episodes(run_dir) == list(range(1, budget + 1))
    assert 'sim_node x1' in run.output and 'learner_node x' not in run.output, \
        run.output[-2000:]
    said = learner_log.read_bytes()[before_kill:].decode(errors='replace')
    assert LEARNER_NOTICED.search(said), said[-3000:]  # noticed the kill, not earlier


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(420)
def test_a_killed_sim_node_is_restarted_and_physics_training_completes(runner, ros_env,
                                                                       tmp_path):
    """The physics graph (sim, perception, graph skill server, reward, learner): SIGKILL
    of the sim node while the learner waits on it. The supervisor restarts it, the
    learner lives through it and loses at most the step under way (that episode is
    truncated, or the reset under way is retried), and the run ends with every episode in
    metrics.csv exactly once."""
    run_dir = tmp_path / 'run'
    budget = 6
    run = _train(runner, tmp_path, 'physics', budget, '--set', 'checkpoint_interval=1')
    token = ros_env['OCM_TEST_PROCESS']
    run.wait_for('episodes, success', 240)
    assert wait_until(lambda: (run_dir / 'metrics.csv').exists()
                      and len(_episodes(run_dir)) >= 1, 240.0), run.output[-3000:]
    learner_log = tmp_path / 'logs' / 'learner_node.log'
    before_kill = learner_log.stat().st_size  # what the learner said before
    _kill_and_see_restart(run, token, 'sim_node', freeze=True)
    code = run.wait(360)
    assert code == 0, run.output[-4000:]
    assert (run_dir / 'DONE').exists()
    assert f'{budget}/{budget} episodes' in run.output
    assert _episodes(run_dir) == list(range(1, budget + 1))
    assert 'sim_node x1' in run.output, run.output[-2000:]
    # The learner lived through it: the skill server's INTERNAL_ERROR result (no scene:
    # its world is unknown until a reset) used to end the learner ("the graph failed:
    # 'scene has no objects'"), restarted by the supervisor.
    said = learner_log.read_bytes()[before_kill:].decode(errors='replace')
    whole = learner_log.read_text()
    assert 'the graph failed' not in whole, whole[-3000:]
    assert 'learner_node x' not in run.output, run.output[-2000:]
    assert LEARNER_NOTICED.search(said), said[-3000:]  # noticed the kill, not earlier


@pytest.mark.ros
def test_runner_refuses_a_deploy_without_checkpoint(ros_env, tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'ocm_bringup.cli', 'graph', '--mode',
                           'deploy', '--backend', 'abstract', '--log-dir', str(tmp_path)],
                          env=ros_env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'deploy mode needs a checkpoint' in proc.stderr and 'Traceback' not in proc.stderr


# -- the launch file of real ROS installs -----------------------------------------------
def test_launch_file_compiles_and_builds_from_the_runner_table(tmp_path):
    """docker/launch/ocm_graph.launch.py cannot run here (no ros2 launch): it compiles,
    takes its nodes from `graph_nodes` (package, executable, parameters of each spec, not
    a copy) and declares exactly the `GRAPH_ARGUMENTS`."""
    from ocm_bringup.graph import GRAPH_ARGUMENTS, graph_config_from_strings, graph_nodes

    py_compile.compile(str(LAUNCH_FILE), cfile=str(tmp_path / 'launch.pyc'), doraise=True)
    tree = ast.parse(LAUNCH_FILE.read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module == 'ocm_bringup.graph' for alias in node.names}
    assert {'graph_nodes', 'GRAPH_ARGUMENTS', 'graph_config_from_strings'} <= imported
    node_calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                  and getattr(n.func, 'id', '') == 'Node']
    assert len(node_calls) == 1
    keywords = {k.arg: ast.unparse(k.value) for k in node_calls[0].keywords}
    assert keywords['package'] == 'spec.package'
    assert keywords['executable'] == 'spec.executable'
    assert keywords['name'] == 'spec.name'
    assert keywords['parameters'] == '[spec.params]'
    # No node name, package or parameter is spelled out in the launch file.
    text = LAUNCH_FILE.read_text().split('"""', 2)[2]
    for spec in graph_nodes(graph_config_from_strings({'mode': 'train'})):
        assert f"'{spec.executable}'" not in text and f"'{spec.package}'" not in text
    # The arguments give the runner's defaults.
    defaults = graph_config_from_strings({})
    assert (defaults.task, defaults.mode, defaults.backend) == ('b', 'idle', 'physics')
    assert set(GRAPH_ARGUMENTS) >= {'task', 'mode', 'backend', 'checkpoint', 'run_dir',
                                    'episodes', 'seed'}


def test_graph_table_names_every_node_of_each_mode_and_backend():
    from ocm_bringup.graph import graph_config_from_strings, graph_nodes

    def names(**values):
        return [s.name for s in graph_nodes(graph_config_from_strings(values))]

    assert names(mode='train', backend='physics') == [
        'sim_node', 'perception_node', 'skill_server', 'reward_node', 'learner_node']
    assert names(mode='idle', backend='abstract') == ['skill_server', 'reward_node']
    physics = {s.name: s for s in graph_nodes(graph_config_from_strings(
        {'mode': 'deploy', 'checkpoint': 'x.pt', 'skill_backend': 'physics'}))}
    assert physics['skill_server'].params['backend'] == 'physics'
    assert physics['skill_server'].after == ('sim_node', 'perception_node')
    assert physics['learner_node'].params['checkpoint'] == 'x.pt'
    assert physics['learner_node'].ros_args()[:3] == ['--ros-args', '-p', 'mode:=deploy']
    abstract = {s.name: s for s in graph_nodes(graph_config_from_strings(
        {'backend': 'abstract', 'skill_backend': 'graph'}))}
    assert abstract['skill_server'].params['backend'] == 'abstract'
    assert names(mode='train', backend='abstract', abstract_world='sim_node') == [
        'sim_node', 'perception_node', 'skill_server', 'reward_node', 'learner_node']
    on_sim = {s.name: s for s in graph_nodes(graph_config_from_strings(
        {'backend': 'abstract', 'abstract_world': 'sim_node'}))}
    assert on_sim['sim_node'].params['backend'] == 'abstract'
    assert '/ocm/sim/run_skill' in on_sim['sim_node'].services
    assert on_sim['sim_node'].actions == ()
    assert on_sim['skill_server'].params['backend'] == 'graph_abstract'
    assert on_sim['skill_server'].after == ('sim_node', 'perception_node')
    with pytest.raises(ValueError, match='abstract_world must be one of'):
        graph_config_from_strings({'abstract_world': 'reward_node'})
    with pytest.raises(ValueError, match='abstract_world applies to the abstract backend'):
        graph_config_from_strings({'abstract_world': 'sim_node'})  # physics by default
    with pytest.raises(ValueError, match='deploy mode needs a checkpoint'):
        graph_config_from_strings({'mode': 'deploy'})
    with pytest.raises(ValueError, match='seed must be an integer'):
        graph_config_from_strings({'seed': 'x'})
    with pytest.raises(ValueError, match='unknown graph arguments: nope'):
        graph_config_from_strings({'nope': '1'})
    # The learner's skill calls: RunSkill on an abstract server unless asked otherwise.
    assert physics['learner_node'].params['skill_call'] == 'auto'
    forced = {s.name: s for s in graph_nodes(graph_config_from_strings(
        {'mode': 'train', 'backend': 'abstract', 'skill_call': 'action'}))}
    assert 'skill_call:=action' in forced['learner_node'].ros_args()
    with pytest.raises(ValueError, match='skill_call must be one of'):
        graph_config_from_strings({'mode': 'train', 'skill_call': 'topic'})
    from ocm_bringup.graph import demo_graph_config, SKILL_CALLS
    from ocm_ros.ros_backend import SKILL_CALLS as BACKEND_SKILL_CALLS

    assert SKILL_CALLS == BACKEND_SKILL_CALLS
    for backend in ('abstract', 'physics'):  # the demo's recording follows the goals
        demo = demo_graph_config('b', backend, 'ocm', 'mappo', 3, Path('run'), Path('logs'))
        learner = {s.name: s for s in graph_nodes(demo)}['learner_node']
        assert 'skill_call:=action' in learner.ros_args()


def test_training_progress_counts_episodes_and_shows_other_reports():
    """A report that is not a finished episode (no episode number) is shown, not a crash
    of the runner (it was: int(None) stopped the whole graph)."""
    import io

    from ocm_bringup.graph import progress_bar, TrainingProgress

    out = io.StringIO()
    progress = TrainingProgress(4, out=out)
    for episode, success in ((1, False), (2, True), (2, True), (3, True)):
        progress.update({'episode': episode, 'success': success})
    progress.update({'mode': 'train', 'episode': None, 'truncated': True})
    progress.update({'episode': 4, 'success': True})
    lines = out.getvalue().splitlines()
    assert lines[-1] == progress_bar(4, 4, [False, True, True, True])
    assert lines[-1].endswith('4/4 episodes, success 75% (last 4)')
    assert '[learner] {"mode": "train", "episode": null, "truncated": true}' in lines
    assert progress.done == 4 and len(progress.successes) == 4  # the repeat is ignored



# Runs the graph runner with a SIGTERM raised in the runner the moment its first node's
# process exists: inside subprocess.Popen, before the runner has recorded the process.
_SIGTERM_RIGHT_AFTER_A_NODE_STARTS = _runner_with("""
_popen_init = subprocess.Popen.__init__


def popen_init(self, args, *rest, **kwargs):
    _popen_init(self, args, *rest, **kwargs)
    if 'ocm_bringup.cli' in args:
        sigterm_once(f'node pid {self.pid}')


subprocess.Popen.__init__ = popen_init
""")


@pytest.mark.ros
@pytest.mark.timeout(180)
def test_a_stop_signal_right_after_a_node_process_starts_still_stops_that_node(ros_env,
                                                                              tmp_path):
    """The runner recorded a node's process only after Popen returned. A SIGTERM in
    between raised there: the stop did not know the node, which runs in its own session,
    and it outlived the runner. Now the signal waits until the process is recorded."""
    token = ros_env['OCM_TEST_PROCESS']
    try:
        proc = subprocess.run(
            [sys.executable, '-c', _SIGTERM_RIGHT_AFTER_A_NODE_STARTS, 'graph', '--task',
             'b', '--backend', 'abstract', '--log-dir', str(tmp_path)],
            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            timeout=120, start_new_session=True)
    finally:
        leaked = kill_leftovers(token, 10.0)
    assert re.search(r'node pid \d+', proc.stdout), proc.stdout[-3000:]
    assert proc.returncode == 130 and 'interrupted' in proc.stdout, proc.stdout[-3000:]
    assert 'ocm graph up' not in proc.stdout  # stopped during the start, as it was asked
    assert not leaked, f'graph left processes behind: {leaked}'


@pytest.mark.ros
@pytest.mark.timeout(240)
def test_a_reader_that_goes_away_mid_training_stops_every_node_and_ends_141(ros_env,
                                                                           tmp_path):
    """``ocm graph --mode train ... | head -1``: the next progress line met a closed pipe,
    and the stop's own 'stopping the learner' line raised BrokenPipeError again, half-way
    into the stop: the learner and every other node were left running. Now the stop's
    lines cannot end it, and the runner ends as a shell tool would (141, no traceback)."""
    stderr_path = tmp_path / 'stderr.txt'
    token = ros_env['OCM_TEST_PROCESS']
    with open(stderr_path, 'w') as stderr:
        # 300 episodes: the first progress line after "up" comes at episode 30, long
        # before the learner is done, so the stop finds it running.
        proc = subprocess.Popen(
            [sys.executable, '-m', 'ocm_bringup.cli', 'graph', '--task', 'b', '--backend',
             'abstract', '--mode', 'train', '--episodes', '300', '--run-dir',
             str(tmp_path / 'run'), '--log-dir', str(tmp_path / 'logs'), *SMALL],
            env=ros_env, stdout=subprocess.PIPE, stderr=stderr, text=True,
            start_new_session=True)
    try:
        line = ''
        while 'ocm graph up' not in line:
            line = proc.stdout.readline()
            assert line, f'graph runner exited before it was up: {stderr_path.read_text()}'
        assert len(find_marked_processes(token)) >= 4  # the runner and three nodes
        proc.stdout.close()  # the reader goes away; the runner's next line meets no one
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
        leaked = kill_leftovers(token, 10.0)
    errors = stderr_path.read_text()
    assert code == 141, errors[-3000:]
    assert 'Traceback' not in errors and 'BrokenPipeError' not in errors, errors[-3000:]
    assert not leaked, f'graph left processes behind: {leaked}'
