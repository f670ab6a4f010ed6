"""A fast, deterministic stand-in for the experiment backend (synthetic learning curves).

Curves rise from the random return to the optimal return with a time constant that depends
on the method, so the verdicts are predictable: OCM is faster than linear and MAPPO < PPO <
A3C. Environment variables drive the failure modes the tests need:

- ``FAKE_FAIL_AT=<episode>``: a training crashes at that episode (after a checkpoint);
- ``FAKE_EPISODE_SLEEP=<seconds>``: sleep per episode (to interrupt a run);
- ``FAKE_IGNORE_TERM=1``: a training ignores SIGTERM (a job slow to checkpoint and stop).

Every train call appends ``<run_id> start=<episode>`` to ``<results>/calls.log``.
"""

import csv
import json
import os
from pathlib import Path
import signal
import time

import numpy as np

RANDOM_RETURN = -40.0
OPTIMAL_RETURN = 10.0
TAU = {'mappo': 10.0, 'ppo': 20.0, 'a3c': 35.0, 'sb3_ppo': 25.0, 'sb3_maskppo': 12.0}


def cores(spec):
    """A3C takes two cores."""
    return 2 if spec.algo == 'a3c' else 1


def curve(spec) -> np.ndarray:
    """The run's full synthetic reward curve."""
    rng = np.random.default_rng(spec.seed * 1000 + sum(map(ord, spec.method)))
    tau = TAU[spec.algo] * (1.0 if spec.reward == 'ocm' else 2.0)
    if spec.variant:
        tau *= 0.8
    ep = np.arange(1, spec.episodes + 1)
    base = RANDOM_RETURN + (OPTIMAL_RETURN - RANDOM_RETURN) * (1 - np.exp(-ep / tau))
    return base + rng.normal(0, 1.0, ep.size)


def _results_of(run_dir: Path) -> Path:
    """<results>/runs/<task>/<method>/seed<k> -> <results>."""
    return Path(run_dir).parents[3]


def train(spec, run_dir, progress=False):
    """Write metrics.csv episode by episode with a checkpoint every 5 episodes."""
    run_dir = Path(run_dir)
    ck = run_dir / 'checkpoints'
    ck.mkdir(parents=True, exist_ok=True)
    latest = ck / 'latest.pt'
    start = json.loads(latest.read_text())['episode'] if latest.exists() else 0
    with open(_results_of(run_dir) / 'calls.log', 'a') as f:
        f.write(f'{spec.run_id} start={start}\n')
    rewards = curve(spec)
    metrics = run_dir / 'metrics.csv'
    rows = []
    if start and metrics.exists():
        with open(metrics) as f:
            rows = [r for r in list(csv.reader(f))[1:] if int(r[0]) <= start]
    if os.environ.get('FAKE_IGNORE_TERM') == '1':
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    fail_at = int(os.environ.get('FAKE_FAIL_AT', '0'))
    sleep = float(os.environ.get('FAKE_EPISODE_SLEEP', '0'))
    (run_dir / 'config.yaml').write_text(f'task: {spec.task}\nalgo: {spec.algo}\n')
    for e in range(start + 1, spec.episodes + 1):
        if sleep:
            time.sleep(sleep)
        rows.append([e, e * 10, f'{rewards[e - 1]:.6f}', 10, int(rewards[e - 1] > 5),
                     f'{e * 0.01:.3f}'])
        if e % 5 == 0:
            _write(metrics, rows)
            latest.write_text(json.dumps({'episode': e}))
        if fail_at and e == fail_at:
            raise RuntimeError(f'fake crash at episode {e}')
    _write(metrics, rows)
    (ck / 'final.pt').write_text(json.dumps({'episode': spec.episodes}))
    (run_dir / 'DONE').write_text('done\n')


def _write(path, rows):
    """Rewrite metrics.csv."""
    with open(path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['episode', 'global_step', 'episode_reward', 'episode_length', 'success',
                    'wall_time'])
        w.writerows(rows)


def evaluate(spec, run_dir, episodes, seed):
    """A success rate that depends on the method."""
    return {'success_rate': 0.9 if spec.reward == 'ocm' else 0.7, 'mean_reward': 1.0,
            'mean_steps': 5.0}


def reference_returns(task, reward, episodes, seed):
    """Constant references matching the synthetic curves."""
    return {'task': task, 'reward': reward, 'random_return': RANDOM_RETURN,
            'optimal_return': OPTIMAL_RETURN, 'episodes': episodes, 'seed': seed}
