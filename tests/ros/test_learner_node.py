"""The learner node (issue 10): training over the graph is training in-process.

A real skill server (abstract backend) and reward node run as processes; the learner node
runs as a third one and writes its run folder. The same `run_training` in this process,
with the same seed, budget and episode seeding (`episode_seeded_vec_env` over the abstract
backend), must write the same metrics.csv and updates.csv (wall-clock columns aside) and
the same final weights. num_envs is 1 on both sides: one skill server has one world.
The abstract world is owned either by the skill server (the default graph) or by
``sim_node backend:=abstract`` behind a perception node (``--abstract-world sim_node``).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from harness.processes import wait_for_service, wait_until

pytestmark = pytest.mark.ros

TASK = 'b'
SEED = 0
EPISODES = 6
#: Episodes of the ocppo run over the graph: enough updates for relabelled stretches.
OCPPO_EPISODES = 12
#: Small rollouts: several updates within the budget.
OVERRIDES = 'num_steps=16;num_minibatches=2;update_epochs=2;critic_epochs=2'
OVERRIDES_DICT = {'num_steps': 16, 'num_minibatches': 2, 'update_epochs': 2,
                  'critic_epochs': 2, 'num_envs': 1}
#: Columns that measure the wall clock, not the learning.
CLOCK_COLUMNS = ('wall_time', 'steps_per_second')


def _start_graph(launch, ros_session, task=TASK, world='skill_server'):
    from ocm_interfaces.srv import ComputeReward, ResetWorld

    if world == 'sim_node':
        launch('ocm_sim', 'sim_node', '--ros-args', '-p', 'backend:=abstract',
               '-p', f'task:={task}')
        launch('ocm_perception', 'perception_node', '--ros-args', '-p', f'task:={task}')
    launch('ocm_skills', 'skill_server', '--ros-args', '-p',
           f'backend:={"graph_abstract" if world == "sim_node" else "abstract"}',
           '-p', f'task:={task}')
    launch('ocm_learner', 'reward_node', '--ros-args', '-p', f'task:={task}')
    wait_for_service(ros_session, ResetWorld, '/ocm/reset_world', timeout_s=60.0)
    wait_for_service(ros_session, ComputeReward, '/ocm/compute_reward', timeout_s=60.0)


def _learner(launch, *params):
    args = ['--ros-args']
    for param in params:
        args += ['-p', param]
    return launch('ocm_learner', 'learner_node', *args)


def _wait_exit(proc, timeout_s=240.0) -> int:
    try:
        return proc.popen.wait(timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f'the learner node still runs after {timeout_s} s:\n'
                    f'{proc.output()[-4000:]}')


def _rows(path: Path) -> list[dict]:
    with open(path, newline='') as fh:
        return [{k: v for k, v in row.items() if k not in CLOCK_COLUMNS}
                for row in csv.DictReader(fh)]


def _final_learner(run_dir: Path) -> dict:
    from ocm_learner.algos.checkpoint import load_checkpoint

    return load_checkpoint(run_dir / 'checkpoints' / 'final.pt')['learner']


def _assert_same_tensors(ours, theirs, where='learner'):
    import torch

    if isinstance(ours, torch.Tensor):
        assert torch.equal(ours, theirs), f'{where} differs'
    elif isinstance(ours, dict):
        assert ours.keys() == theirs.keys(), where
        for key in ours:
            _assert_same_tensors(ours[key], theirs[key], f'{where}.{key}')
    elif isinstance(ours, (list, tuple)):
        assert len(ours) == len(theirs), where
        for i, (a, b) in enumerate(zip(ours, theirs)):
            _assert_same_tensors(a, b, f'{where}[{i}]')
    else:
        assert ours == theirs, f'{where}: {ours!r} != {theirs!r}'


def _in_process(run_dir: Path, algo='mappo'):
    from ocm_learner.learner_node import episode_seeded_vec_env
    from ocm_learner.train import run_training

    return run_training(TASK, algo, 'ocm', SEED, run_dir, episodes=EPISODES,
                        overrides=OVERRIDES_DICT, resume=False, progress=False,
                        make_vec_env=episode_seeded_vec_env())


def _assert_same_run(graph_dir: Path, local_dir: Path, episodes: int = EPISODES) -> None:
    graph_rows, local_rows = _rows(graph_dir / 'metrics.csv'), _rows(local_dir / 'metrics.csv')
    assert len(graph_rows) == episodes
    assert graph_rows == local_rows
    assert _rows(graph_dir / 'updates.csv') == _rows(local_dir / 'updates.csv')
    _assert_same_tensors(_final_learner(graph_dir), _final_learner(local_dir))
    for name in ('config.yaml', 'DONE', 'checkpoints/latest.pt'):
        assert (graph_dir / name).exists(), name
    assert any((graph_dir / 'tb').iterdir())


@pytest.mark.parametrize('world', ['skill_server', 'sim_node'])
def test_training_over_the_graph_gives_the_in_process_transitions(launch, ros_session,
                                                                   tmp_path, world):
    _start_graph(launch, ros_session, world=world)
    graph_dir = tmp_path / 'graph'
    proc = _learner(launch, f'task:={TASK}', f'seed:={SEED}', f'episodes:={EPISODES}',
                    f'run_dir:={graph_dir}', f'overrides:={OVERRIDES}')
    code = _wait_exit(proc)
    log = proc.output()
    assert code == 0, log[-4000:]
    assert 'Traceback' not in log, log
    _in_process(tmp_path / 'local')
    _assert_same_run(graph_dir, tmp_path / 'local')


def test_the_default_learner_trains_over_the_graph_as_in_process(launch, ros_session,
                                                                 tmp_path):
    """ocppo (./ocm train's default learner) over the abstract graph: the same transitions,
    updates and weights as in process, hindsight relabelling included (the sync env's
    raw states are the perceived scenes). Before, the node took mappo and ppo only."""
    _start_graph(launch, ros_session)
    graph_dir = tmp_path / 'graph'
    overrides = 'num_steps=20;update_epochs=2;eval_interval=0'
    proc = _learner(launch, f'task:={TASK}', f'seed:={SEED}', 'algo:=ocppo',
                    f'episodes:={OCPPO_EPISODES}', f'run_dir:={graph_dir}',
                    f'overrides:={overrides}')
    code = _wait_exit(proc)
    assert code == 0, proc.output()[-4000:]
    from ocm_learner.learner_node import episode_seeded_vec_env
    from ocm_learner.train import run_training

    local = tmp_path / 'local'
    run_training(TASK, 'ocppo', 'ocm', SEED, local, episodes=OCPPO_EPISODES,
                 overrides={'num_steps': 20, 'update_epochs': 2, 'eval_interval': 0,
                            'num_envs': 1, 'vectorization': 'sync'},
                 resume=False, progress=False, make_vec_env=episode_seeded_vec_env())
    _assert_same_run(graph_dir, local, OCPPO_EPISODES)
    updates = _rows(graph_dir / 'updates.csv')
    assert sum(int(float(u['hindsight_transitions'])) for u in updates) > 0


def test_a_stopped_training_resumes_on_the_same_curve(launch, ros_session, tmp_path):
    """SIGTERM mid-training writes a checkpoint; a restart finishes the same curve."""
    from std_msgs.msg import String

    from ocm_learner.learner_node import EPISODE_REPORT_QOS

    _start_graph(launch, ros_session)
    reports = []
    ros_session.node.create_subscription(String, '/ocm/learner/episodes',
                                         lambda m: reports.append(json.loads(m.data)),
                                         EPISODE_REPORT_QOS)
    graph_dir = tmp_path / 'graph'
    # 14-step rollouts: no update boundary of this seed's run is an episode's end (with
    # 16, boundary 80 is the end of episode 4, and a late SIGTERM stopped between two
    # episodes), so wherever the stop lands, it lands inside an episode.
    overrides = OVERRIDES.replace('num_steps=16', 'num_steps=14')
    params = (f'task:={TASK}', f'seed:={SEED}', f'episodes:={EPISODES}',
              f'run_dir:={graph_dir}', f'overrides:={overrides};checkpoint_interval=1')
    proc = _learner(launch, *params)
    assert ros_session.wait_for(lambda: len(reports) >= 2 or not proc.alive(), 120.0)
    assert proc.alive(), proc.output()[-4000:]
    proc.signal(signal.SIGTERM)
    assert _wait_exit(proc, 60.0) == 0, proc.output()[-4000:]
    assert 'checkpoint' in proc.output()
    assert not (graph_dir / 'DONE').exists()
    from ocm_learner.algos.checkpoint import load_checkpoint

    # Stopped inside an episode: the restart must rebuild it on the skill server.
    stopped = load_checkpoint(graph_dir / 'checkpoints' / 'latest.pt')
    assert stopped['runner']['env_states'][0]['episode_actions']
    resumed = _learner(launch, *params)
    assert _wait_exit(resumed) == 0, resumed.output()[-4000:]
    local = tmp_path / 'local'
    from ocm_learner.learner_node import episode_seeded_vec_env
    from ocm_learner.train import run_training

    run_training(TASK, 'mappo', 'ocm', SEED, local, episodes=EPISODES,
                 overrides={**OVERRIDES_DICT, 'num_steps': 14, 'checkpoint_interval': 1},
                 resume=False, progress=False, make_vec_env=episode_seeded_vec_env())
    _assert_same_run(graph_dir, local)


def test_deploy_reports_each_episode_like_the_in_process_evaluation(launch, ros_session,
                                                                    tmp_path):
    from std_msgs.msg import String

    from ocm_learner.learner_node import EPISODE_REPORT_QOS
    from ocm_learner.train import evaluate_checkpoint

    run_dir = _in_process(tmp_path / 'local')
    _start_graph(launch, ros_session)
    reports = []
    ros_session.node.create_subscription(String, '/ocm/learner/episodes',
                                         lambda m: reports.append(json.loads(m.data)),
                                         EPISODE_REPORT_QOS)
    proc = _learner(launch, 'mode:=deploy', f'task:={TASK}', 'seed:=100', 'episodes:=3',
                    f'checkpoint:={run_dir}')
    assert _wait_exit(proc) == 0, proc.output()[-4000:]
    assert ros_session.wait_for(lambda: any(r.get('summary') for r in reports), 10.0)
    episodes = [r for r in reports if not r.get('summary')]
    expected = evaluate_checkpoint(run_dir, episodes=3, seed=100)
    assert [r['seed'] for r in episodes] == [100, 101, 102]
    assert [r['success'] for r in episodes] == expected.successes
    assert [r['reward'] for r in episodes] == pytest.approx(expected.rewards, abs=1e-9)
    summary = [r for r in reports if r.get('summary')][0]
    assert summary['success_rate'] == pytest.approx(expected.success_rate)
    assert 'success rate' in proc.output()


@pytest.mark.parametrize('param', ['algo:=a3c', 'mode:=fly', 'task:=no_such_task',
                                   'overrides:=num_envs=4', 'overrides:=num_steps',
                                   'overrides:=no_such_key=1', 'mode:=deploy',
                                   'seed:=-1', 'max_lost_in_a_row:=0'])
def test_a_bad_parameter_stops_the_node_at_start_with_exit_code_2(launch, param):
    proc = _learner(launch, param)
    assert _wait_exit(proc, 60.0) == 2, proc.output()[-3000:]
    assert 'Traceback' not in proc.output()


def test_a_missing_peer_is_waited_for_and_reported_then_a_signal_stops_it(launch, tmp_path):
    proc = _learner(launch, 'peer_report_s:=0.5', f'run_dir:={tmp_path / "run"}')

    assert wait_until(lambda: 'waiting for skill_server' in proc.output()
                      or not proc.alive(), 60.0), proc.output()
    assert proc.alive(), proc.output()
    assert 'reward_node' in proc.output()
    proc.signal(signal.SIGINT)
    assert _wait_exit(proc, 10.0) == 0, proc.output()
    assert 'Traceback' not in proc.output()


@pytest.mark.parametrize('first, second, burst', [(signal.SIGINT, signal.SIGINT, False),
                                                  (signal.SIGTERM, signal.SIGINT, False),
                                                  (signal.SIGINT, signal.SIGINT, True)],
                         ids=['SIGINT-SIGINT', 'SIGTERM-SIGINT', 'SIGINT-burst'])
def test_a_second_signal_mid_training_stops_the_learner_node_at_once(launch, ros_session,
                                                                     tmp_path, first,
                                                                     second, burst):
    """The second signal stops at once, cleanly: exit 0, and no abort of the spin thread's
    (events) executor ("terminate called ...", "Destroying callback manager ...").

    The burst (a signal every 20 ms until the process is gone, as from an impatient user
    or supervisor) also reaches the node in its clean-up and in Python's finalisation,
    which used to end the process by the signal (exit -2) after a clean stop."""
    from std_msgs.msg import String

    from ocm_learner.learner_node import EPISODE_REPORT_QOS

    _start_graph(launch, ros_session)
    steps = []
    ros_session.node.create_subscription(String, '/ocm/learner/steps',
                                         lambda m: steps.append(json.loads(m.data)),
                                         EPISODE_REPORT_QOS)
    # Without the burst, a rollout longer than the test: the first signal's stop "at the
    # next update" cannot come before the second signal (with 16 steps it did, and the
    # second one only met the clean-up). The burst is about the clean-up: short rollouts.
    overrides = OVERRIDES if burst else 'num_steps=20000'
    proc = _learner(launch, f'task:={TASK}', f'seed:={SEED}', 'episodes:=10000',
                    f'run_dir:={tmp_path / "run"}', f'overrides:={overrides}')
    assert ros_session.wait_for(lambda: len(steps) >= 3 or not proc.alive(), 120.0)
    assert proc.alive(), proc.output()[-4000:]
    proc.signal(first)
    # Two signals before the node's handler ran would be taken as one: the second goes
    # out once the first one's line is in the log.
    assert wait_until(lambda: 'stopping at the next update' in proc.output(), 30.0), \
        proc.output()[-3000:]
    proc.signal(second)
    deadline = time.monotonic() + 30.0
    while burst and proc.popen.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
        proc.signal(second)
    code = _wait_exit(proc, 30.0)
    log = proc.output()
    assert code == 0, log[-4000:]
    for text in ('terminate called', 'Destroying callback manager', 'Traceback'):
        assert text not in log, log[-4000:]
    if not burst:  # stopped by the second signal, not at an update boundary
        assert 'stopped after' not in log, log[-4000:]


def test_sigterm_after_sigint_mid_rollout_stops_the_learner_node_at_once(launch, ros_session,
                                                                        tmp_path):
    """SIGINT asks for a stop at the next update; SIGTERM after it (the runner's "stop at
    once") must not wait for that update. It used to: during training, the training
    loop's own Ctrl-C handler took SIGINT and shared no state with the node's, so the
    SIGTERM counted as a first request. The rollout here is far longer than the test."""
    from std_msgs.msg import String

    from ocm_learner.learner_node import EPISODE_REPORT_QOS

    _start_graph(launch, ros_session)
    steps = []
    ros_session.node.create_subscription(String, '/ocm/learner/steps',
                                         lambda m: steps.append(json.loads(m.data)),
                                         EPISODE_REPORT_QOS)
    proc = _learner(launch, f'task:={TASK}', f'seed:={SEED}', 'episodes:=10000',
                    f'run_dir:={tmp_path / "run"}', 'overrides:=num_steps=20000')
    assert ros_session.wait_for(lambda: len(steps) >= 3 or not proc.alive(), 120.0)
    assert proc.alive(), proc.output()[-4000:]
    proc.signal(signal.SIGINT)
    assert wait_until(lambda: 'stopping at the next update' in proc.output(), 30.0), \
        proc.output()[-3000:]  # the first signal was taken: the second is not merged
    proc.signal(signal.SIGTERM)
    code = _wait_exit(proc, 60.0)
    log = proc.output()
    assert code == 0, log[-4000:]
    # No update boundary was reached: the stop was at once, not "at the next update".
    assert 'stopped after' not in log, log[-4000:]
    assert 'Traceback' not in log, log[-4000:]


@pytest.mark.parametrize('text, expected', [
    ('num_envs=1.0;gamma=0.9', {'num_envs': 1, 'gamma': '0.9'}),
    (' num_envs = 01 ', {'num_envs': 1}),
    ('', {'num_envs': 1}),
])
def test_the_overrides_parameter_reads_num_envs_as_a_number(text, expected):
    """num_envs=1.0 was refused: the check compared the text with '1'."""
    from ocm_learner.learner_node import parse_overrides

    assert parse_overrides(text) == expected


@pytest.mark.parametrize('text, message', [('num_envs=2', 'num_envs must be 1'),
                                           ('gamma=0.9;gamma=0.8', 'given twice'),
                                           ('num_steps', 'key=value')])
def test_a_bad_overrides_parameter_is_refused(text, message):
    from ocm_learner.learner_node import parse_overrides

    with pytest.raises(ValueError, match=message):
        parse_overrides(text)


def test_the_default_learner_trains_over_the_graph_in_the_sync_env():
    """ocppo's default vectorization (the batched in-process env) cannot reach a skill
    server: over the graph it is 'sync', and 'batched' is refused."""
    from ocm_learner.learner_node import GRAPH_ALGOS, parse_overrides

    assert 'ocppo' in GRAPH_ALGOS
    assert parse_overrides('', 'ocppo') == {'num_envs': 1, 'vectorization': 'sync'}
    assert parse_overrides('', 'mappo') == {'num_envs': 1}
    with pytest.raises(ValueError, match="vectorization must be 'sync'"):
        parse_overrides('vectorization=batched', 'ocppo')


#: A learner node whose stop request is set by a signal handler every 2 ms while the main
#: thread waits on it, as `recover` does (argv[1]: the run folder).
_STOP_REQUEST_UNDER_SIGNALS = """
import signal, sys, time
import rclpy
from ocm_learner.learner_node import LearnerNode
rclpy.init(args=['--ros-args', '-p', 'task:=b', '-p', f'run_dir:={sys.argv[1]}'])
node = LearnerNode()
signal.signal(signal.SIGALRM, lambda _signum, _frame: node.stop_requested.set())
signal.setitimer(signal.ITIMER_REAL, 0.002, 0.002)
waits, end = 0, time.monotonic() + 2.0
while time.monotonic() < end:
    if waits % 1000 == 0:  # now and then a fresh request of the node's own kind, whose wait
        node.stop_requested = type(node.stop_requested)()  # sleeps until a signal sets it
    node.stop_requested.wait(0.001)
    waits += 1
signal.setitimer(signal.ITIMER_REAL, 0.0)
print(f'survived {waits} waits', flush=True)
node.destroy_node()
rclpy.try_shutdown()
"""


def test_the_stop_request_can_be_set_by_a_signal_while_the_main_thread_waits_on_it(ros_env,
                                                                                  tmp_path):
    """The learner node's stop request was a `threading.Event`, set by its signal
    handlers. A handler that lands while the main thread is inside the event's `wait`
    (`recover` waits on it) blocks on the event's lock, which its own thread holds: the
    node hung on Ctrl-C, and a second Ctrl-C's handler blocked the same way. Under a
    signal every 2 ms the old node's handlers nested on that lock until RecursionError
    ended the process, within a second."""
    proc = subprocess.run([sys.executable, '-c', _STOP_REQUEST_UNDER_SIGNALS,
                           str(tmp_path / 'run')], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert 'survived' in proc.stdout, proc.stderr[-3000:]
