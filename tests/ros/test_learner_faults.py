"""Faults during training over the graph (issue 10, "Faults and bad input").

- A step whose goal or reward is lost is no transition: the on-policy runner ends the
  episode as truncated after its last real step (bootstrapped), stores nothing for the
  lost step and fills the rollout slot with the next real step (in-process, no ROS).
- ``kill -9`` of the skill server, or of the reward node, mid-training: the learner node
  notices within 5 s, ends the episode as truncated, waits for the peer (restarted here
  by the test, as a supervisor would), resets with the next seed and finishes its budget
  with every episode in metrics.csv once and in order.
- ``kill -9`` of the learner node: a restart resumes from the last checkpoint and writes
  the curve of an uninterrupted run, without duplicates.

The nodes are real processes on the abstract backend (tests/conftest.py ``launch``).
"""
from __future__ import annotations

import copy
import csv
import json
from pathlib import Path
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from harness.processes import wait_for_service, wait_until

TASK = 'b'
SEED = 0
EPISODES = 14
#: The learner node's ``overrides`` parameter per algorithm (ocppo, whose critic steps
#: interleave with the actor's, has no critic_epochs). In-process runs take the node's
#: own reading of it, `learner_node.parse_overrides` (num_envs 1, ocppo's sync env).
OVERRIDES = {'mappo': 'num_steps=16;num_minibatches=2;update_epochs=2;critic_epochs=2',
             'ocppo': 'num_steps=16;num_minibatches=2;update_epochs=2'}
#: The issue's bound on noticing a killed peer.
NOTICE_BOUND_S = 5.0
#: Columns that measure the wall clock, not the learning.
CLOCK_COLUMNS = ('wall_time', 'steps_per_second')


# -- the runner: a lost step is no transition (no ROS) ------------------------------------
def _losing_env_class(lose_at: set[int], journal: list):
    """EpisodeSeededEnv (abstract) whose steps number ``lose_at`` (1-based, over the
    whole run) are lost the way `RosManipulationEnv` loses them. ``journal`` gets
    ('real', obs before) for a real step and ('lost', obs before, real steps of the
    episode) for a lost one."""
    from ocm_learner.algos.onpolicy import STEP_LOST_KEY
    from ocm_learner.learner_node import EpisodeSeededEnv

    class LosingEnv(EpisodeSeededEnv):
        calls = 0

        def reset(self, *, seed=None, options=None):
            obs, info = super().reset(seed=seed, options=options)
            self.obs_now, self.real_steps = obs, 0
            return obs, info

        def step(self, action):
            LosingEnv.calls += 1
            if LosingEnv.calls in lose_at:
                journal.append(('lost', self.obs_now, self.real_steps))
                return self.obs_now, 0.0, False, True, {
                    'action_mask': self.action_mask(), 'success': False,
                    'is_success': False, 'step': self.real_steps, STEP_LOST_KEY: 'test'}
            journal.append(('real', self.obs_now))
            obs, reward, term, trunc, info = super().step(action)
            self.obs_now = obs
            self.real_steps += 1
            return obs, reward, term, trunc, info

    return LosingEnv


def test_a_lost_step_is_not_stored_and_truncates_its_episode(tmp_path):
    from ocm_learner.algos.logger import RunLogger
    from ocm_learner.algos.onpolicy import OnPolicyRunner
    from ocm_learner.learner_node import episode_seeded_vec_env, parse_overrides
    from ocm_learner.train import make_learner, resolve_config

    journal: list = []
    # Step 2 is lost after one real step of its episode, step 3 at its episode's first
    # step, step 8 after four (task b takes more steps than that untrained).
    env_class = _losing_env_class({2, 3, 8}, journal)
    config = resolve_config(TASK, 'mappo', 'ocm', 50,
                            parse_overrides(OVERRIDES['mappo'], 'mappo'))
    vec = episode_seeded_vec_env(env_class=env_class)(TASK, 1, SEED, 'ocm', False,
                                                     'abstract')
    learner = make_learner('mappo', int(np.prod(vec.single_observation_space.shape)),
                           int(vec.single_action_space.nvec[1]), config)
    logger = RunLogger(tmp_path, tensorboard=False)
    rows = []
    runner = OnPolicyRunner(learner, vec, config, logger, SEED, 50, on_episode=rows.append)
    runner.reset()
    before_update = copy.deepcopy(learner)  # the values the rollout was bootstrapped with
    runner._iteration()
    logger.close()
    buf = runner.buffer
    real = [entry[1] for entry in journal if entry[0] == 'real']
    lost = [(entry[1], entry[2], sum(e[0] == 'real' for e in journal[:k]))
            for k, entry in enumerate(journal) if entry[0] == 'lost']
    assert [steps for _obs, steps, _before in lost] == [1, 0, 4], journal
    # Every slot holds a real step, in order: the lost ones are not stored.
    assert len(real) == config.num_steps
    for t, obs in enumerate(real):
        np.testing.assert_array_equal(buf.obs[t, 0].numpy(), obs)
    # An episode that lost a step ends at its last real step, as a truncation
    # bootstrapped with V(the observation the lost step started from).
    for obs, steps, real_before in lost:
        if steps == 0:
            continue
        last = real_before - 1
        assert buf.truncated[last, 0] and not buf.terminated[last, 0], last
        expected = float(before_update.value(torch_tensor(obs))[0])
        assert buf.final_values[last, 0] == pytest.approx(expected, abs=1e-6)
    # One row per episode with a real step (none for the empty one), numbered in order,
    # whose lengths add up to the stored steps.
    assert [r['episode_length'] for r in rows[:2]] == [1, 4]
    assert [r['episode'] for r in rows] == list(range(1, len(rows) + 1))
    assert runner.global_step == config.num_steps
    assert sum(r['episode_length'] for r in rows) + int(runner.ep_length[0]) == \
        config.num_steps


def torch_tensor(obs):
    import torch

    return torch.as_tensor(np.asarray(obs)[None], dtype=torch.float32)


# -- the node graph -----------------------------------------------------------------------
def _skill_server(launch):
    return launch('ocm_skills', 'skill_server', '--ros-args', '-p', 'backend:=abstract',
                  '-p', f'task:={TASK}')


def _reward_node(launch):
    return launch('ocm_learner', 'reward_node', '--ros-args', '-p', f'task:={TASK}')


def _wait_up(ros_session, srv_type, name):
    wait_for_service(ros_session, srv_type, name, timeout_s=60.0)


def _start_graph(launch, ros_session):
    from ocm_interfaces.srv import ComputeReward, ResetWorld

    peers = {'skill_server': _skill_server(launch), 'reward_node': _reward_node(launch)}
    _wait_up(ros_session, ResetWorld, '/ocm/reset_world')
    _wait_up(ros_session, ComputeReward, '/ocm/compute_reward')
    return peers


def _learner(launch, run_dir: Path, overrides: str | None = None, skill_call: str = 'auto',
             algo: str = 'mappo'):
    if overrides is None:
        overrides = OVERRIDES[algo]
    params = (f'task:={TASK}', f'seed:={SEED}', f'episodes:={EPISODES}',
              f'run_dir:={run_dir}', f'overrides:={overrides}', f'skill_call:={skill_call}',
              f'algo:={algo}')
    args = ['--ros-args']
    for param in params:
        args += ['-p', param]
    return launch('ocm_learner', 'learner_node', *args)


def _episode_reports(ros_session) -> list[dict]:
    from std_msgs.msg import String

    from ocm_ros.qos import EPISODE_REPORT_QOS

    reports: list[dict] = []
    ros_session.node.create_subscription(
        String, '/ocm/learner/episodes',
        lambda m: reports.append({**json.loads(m.data), 'at': time.monotonic()}),
        EPISODE_REPORT_QOS)
    return reports


def _wait_exit(proc, timeout_s=120.0) -> int:
    try:
        return proc.popen.wait(timeout_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f'the learner node still runs after {timeout_s} s:\n'
                    f'{proc.output()[-4000:]}')


def _rows(path: Path) -> list[dict]:
    with open(path, newline='') as fh:
        return [{k: v for k, v in row.items() if k not in CLOCK_COLUMNS}
                for row in csv.DictReader(fh)]


def _assert_whole_curve(run_dir: Path) -> list[dict]:
    """Every episode once and in order; the steps the rows count are the steps stored."""
    rows = _rows(run_dir / 'metrics.csv')
    assert [int(r['episode']) for r in rows] == list(range(1, EPISODES + 1))
    lengths = np.cumsum([int(r['episode_length']) for r in rows])
    assert [int(r['global_step']) for r in rows] == lengths.tolist()
    updates = _rows(run_dir / 'updates.csv')
    assert [int(u['update']) for u in updates] == list(range(1, len(updates) + 1))
    assert [int(u['global_step']) for u in updates] == \
        [16 * int(u['update']) for u in updates]
    assert (run_dir / 'DONE').exists()
    return rows


class StepWatch:
    """Freezes a process (SIGSTOP) from the callback of the learner's step reports
    (``/ocm/learner/steps``), as soon as ``count`` steps reported after `arm` time have
    come in and the last of them is a step inside an episode (not its first, nor one of
    its last five: the untrained learner's episodes end after 20 steps).

    An episode of the untrained learner takes about 7 ms a step on a quiet machine, so
    a sleep cannot aim inside one (CI once landed three sleeps in a row in resets). The
    step reports can: the learner has the result, and the reward, of that step, and the
    next of its calls waits on the frozen peer. (The goals' status messages aimed here
    before; on an abstract skill server the learner's skills are RunSkill calls, which
    have no status topic.)
    """

    def __init__(self, ros_session, count: int = 3) -> None:
        from std_msgs.msg import String

        from ocm_ros.qos import EPISODE_REPORT_QOS

        self.count = count
        self.reported = 0
        self.known = 0
        self.target = None
        self.frozen = threading.Event()
        self.lock = threading.Lock()
        ros_session.node.create_subscription(
            String, '/ocm/learner/steps', self._on_step, EPISODE_REPORT_QOS,
            callback_group=ros_session.callback_group)

    def arm(self, proc) -> None:
        with self.lock:
            self.known = self.reported
            self.frozen.clear()
            self.target = proc

    def _on_step(self, msg) -> None:
        step = int(json.loads(msg.data)['step'])
        with self.lock:
            self.reported += 1
            if self.target is not None and self.reported - self.known >= self.count \
                    and 2 <= step <= 15:
                self.target.signal(signal.SIGSTOP)
                self.target = None
                self.frozen.set()


def _kill_peer_mid_episode(launch, ros_session, peer: str, tmp_path,
                           skill_call: str = 'auto', algo: str = 'mappo'):
    """Train, freeze ``peer`` a few steps into an episode (`StepWatch`) so that the
    learner waits on it, kill it with SIGKILL and restart it; until one kill lands inside
    an episode (a kill during a reset has no episode to end)."""
    from ocm_interfaces.srv import ComputeReward, ResetWorld

    peers = _start_graph(launch, ros_session)
    reports = _episode_reports(ros_session)
    steps = StepWatch(ros_session)
    run_dir = tmp_path / 'graph'
    learner = _learner(launch, run_dir, skill_call=skill_call, algo=algo)
    assert ros_session.wait_for(lambda: len(reports) >= 2 or not learner.alive(), 120.0)
    truncated = []
    for _attempt in range(3):
        assert learner.alive(), learner.output()[-4000:]
        started = len(reports)
        assert ros_session.wait_for(
            lambda started=started: len(reports) > started or not learner.alive(), 60.0)
        seen = len(reports)
        noticed = learner.output().count('waiting for the skill server and the reward node')
        proc = peers[peer]
        steps.arm(proc)  # frozen from the step reports, a few steps into the episode
        assert steps.frozen.wait(60.0), f'no steps after episode {seen}: {reports[-3:]}'
        time.sleep(0.3)  # the learner's next call to the frozen peer waits for an answer
        proc.signal(signal.SIGKILL)
        killed_at = time.monotonic()
        proc.popen.wait(10.0)
        assert wait_until(
            lambda seen=seen, noticed=noticed: any(r.get('lost') for r in reports[seen:])
            or learner.output().count('waiting for the skill server and the reward node')
            > noticed, 30.0), learner.output()[-4000:]
        lost = [r for r in reports[seen:] if r.get('lost')]
        notice_at = lost[0]['at'] if lost else time.monotonic()
        assert notice_at - killed_at < NOTICE_BOUND_S, (notice_at - killed_at, lost)
        if peer == 'skill_server':
            peers[peer] = _skill_server(launch)
            _wait_up(ros_session, ResetWorld, '/ocm/reset_world')
        else:
            peers[peer] = _reward_node(launch)
            _wait_up(ros_session, ComputeReward, '/ocm/compute_reward')
        truncated += [r for r in lost if r['steps'] > 0]
        if truncated:
            break
    assert truncated, f'no kill landed inside an episode: {reports}'
    assert _wait_exit(learner) == 0, learner.output()[-4000:]
    log = learner.output()
    assert 'Traceback' not in log, log[-4000:]
    rows = _assert_whole_curve(run_dir)
    for report in truncated:
        if report['episode'] <= EPISODES:  # its row: the real steps, no made-up one
            row = rows[report['episode'] - 1]
            assert int(row['episode_length']) == report['steps'], (row, report)
            assert float(row['episode_reward']) == pytest.approx(report['reward'], abs=1e-5)
            assert row['success'] == '0'
    # The episode after the lost one is reset with the next seed.
    seeds = [r['seed'] for r in reports if 'seed' in r]
    lost_seed = truncated[0]['seed']
    assert lost_seed + 1 in seeds[seeds.index(lost_seed) + 1:], seeds
    return truncated, log


@pytest.mark.ros
@pytest.mark.parametrize('skill_call, algo', [('auto', 'mappo'), ('action', 'mappo'),
                                              ('auto', 'ocppo')])
def test_kill_9_of_the_skill_server_truncates_the_episode_and_training_goes_on(
        launch, ros_session, tmp_path, skill_call, algo):
    """On an abstract server 'auto' sends RunSkill calls; 'action' sends goals through
    the action's services, the physics learner's path: both notice the kill. ocppo, the
    default learner of ./ocm train, records the rollout's env states for hindsight: a
    lost step's state left in would shift them by one, which relabel_rollout refuses
    (the node would fail)."""
    truncated, log = _kill_peer_mid_episode(launch, ros_session, 'skill_server', tmp_path,
                                            skill_call, algo)
    assert 'server died' in truncated[0]['lost'] or 'WorldChangedError' in \
        truncated[0]['lost'], truncated


@pytest.mark.ros
def test_kill_9_of_the_reward_node_truncates_the_episode_and_training_goes_on(
        launch, ros_session, tmp_path):
    truncated, log = _kill_peer_mid_episode(launch, ros_session, 'reward_node', tmp_path)
    assert 'compute_reward' in truncated[0]['lost'], truncated


@pytest.mark.ros
@pytest.mark.parametrize('algo', ['mappo', 'ocppo'])
def test_kill_9_of_the_learner_resumes_from_the_checkpoint_on_the_same_curve(
        launch, ros_session, tmp_path, algo):
    """Rows written after the last checkpoint are dropped and written again identically:
    the curve is the uninterrupted one, each episode once (ocppo: hindsight included)."""
    from ocm_learner.algos.checkpoint import load_checkpoint
    from ocm_learner.learner_node import episode_seeded_vec_env, parse_overrides
    from ocm_learner.train import run_training

    _start_graph(launch, ros_session)
    reports = _episode_reports(ros_session)
    run_dir = tmp_path / 'graph'
    overrides = f'{OVERRIDES[algo]};checkpoint_interval=2'
    learner = _learner(launch, run_dir, overrides, algo=algo)
    latest = run_dir / 'checkpoints' / 'latest.pt'
    ahead = None
    deadline = time.monotonic() + 120.0
    while ahead is None and time.monotonic() < deadline:
        assert ros_session.wait_for(lambda: len(reports) >= 2 or not learner.alive(), 120.0)
        assert learner.alive(), learner.output()[-4000:]
        learner.signal(signal.SIGSTOP)  # a still picture: checkpoint and rows
        rows_now = len(_rows(run_dir / 'metrics.csv')) if latest.exists() else 0
        saved = load_checkpoint(latest)['runner']['episodes'] if latest.exists() else 0
        if rows_now > saved > 0:
            ahead = (saved, rows_now)
            learner.signal(signal.SIGKILL)
        else:
            learner.signal(signal.SIGCONT)
            time.sleep(0.05)
    assert ahead is not None, 'the learner never had rows past its checkpoint'
    learner.popen.wait(10.0)
    assert not (run_dir / 'DONE').exists()
    resumed = _learner(launch, run_dir, overrides, algo=algo)
    assert _wait_exit(resumed) == 0, resumed.output()[-4000:]
    assert 'Traceback' not in resumed.output()
    graph_rows = _assert_whole_curve(run_dir)
    local = tmp_path / 'local'
    run_training(TASK, algo, 'ocm', SEED, local, episodes=EPISODES,
                 overrides=parse_overrides(overrides, algo), resume=False, progress=False,
                 make_vec_env=episode_seeded_vec_env())
    assert graph_rows == _rows(local / 'metrics.csv'), ahead
    assert _rows(run_dir / 'updates.csv') == _rows(local / 'updates.csv')


@pytest.mark.ros
@pytest.mark.parametrize('via_services', [False, True], ids=['action_client', 'services'])
def test_a_thousand_goals_through_a_single_threaded_session_lose_no_response(
        launch, ros_session, via_services):
    """ros2/rclpy#1123: a naive rclpy 7.1 action client lost about 1 goal response in 300
    (the goal then waits for ever). A single-threaded session (the learner node's
    executor) over 1,000 goals, through `ocm_ros.client.LockedActionClient` and through the
    action's services (the learner node's way): every result arrives."""
    from ocm_interfaces.srv import ResetWorld
    from ocm_ros.client import RosSession, SkillClient

    _skill_server(launch)
    _wait_up(ros_session, ResetWorld, '/ocm/reset_world')
    with RosSession('learner_like_client', domain_id=ros_session.context.get_domain_id(),
                    executor='single') as session:
        skills = SkillClient(session, timeout_s=10.0, goals_via_services=via_services)
        assert skills.reset_world(seed=1).success
        objects = ('red_cube', 'yellow_cube')
        for i in range(1000):
            result = skills.execute('move', objects[i % 2])  # RosCallError when lost
            assert result.success, (i, result.error_msg)
