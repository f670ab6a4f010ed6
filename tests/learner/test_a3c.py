"""A3C baseline: asynchronous workers, clean shutdown, metrics, learning task a."""

import csv
import multiprocessing

import pytest
import torch

from ocm_learner.algos.a3c import A3CRunner, SharedAdam
from ocm_learner.algos.config import A3CConfig
from ocm_learner.algos.logger import METRIC_COLUMNS, RunLogger
from ocm_learner.train import evaluate_checkpoint, run_training, TrainingInterrupted

FAST = {'num_workers': 2, 'log_interval': 5}


def read(path):
    with open(path, newline='') as fh:
        return list(csv.DictReader(fh))


def no_children():
    return multiprocessing.active_children() == []


def test_shared_adam_state_is_shared():
    params = [torch.nn.Parameter(torch.zeros(3))]
    opt = SharedAdam(params, lr=0.1)
    state = opt.state[params[0]]
    assert all(v.is_shared() for v in state.values())
    opt.load_state_dict(opt.state_dict())
    assert all(v.is_shared() for v in opt.state[params[0]].values())


def test_two_workers_write_metrics_and_exit(tmp_path):
    run = run_training('a', 'a3c', 'ocm', 0, tmp_path / 'run', episodes=20, overrides=FAST,
                       progress=False)
    assert no_children()
    rows = read(run / 'metrics.csv')
    assert list(rows[0]) == list(METRIC_COLUMNS)
    assert [int(r['episode']) for r in rows] == list(range(1, 21))  # completion order
    assert (run / 'DONE').exists() and (run / 'learning_curve.png').exists()
    assert read(run / 'updates.csv')
    data = torch.load(run / 'checkpoints' / 'final.pt', weights_only=True)
    assert data['algo'] == 'a3c' and data['runner']['episodes'] == 20


def test_spawn_start_method_works(tmp_path):
    over = {'num_workers': 2, 'log_interval': 5, 'start_method': 'spawn'}
    run = run_training('a', 'a3c', 'linear', 0, tmp_path / 'run', episodes=4, overrides=over,
                       progress=False)
    assert len(read(run / 'metrics.csv')) == 4
    assert no_children()


def test_single_worker_is_reproducible(tmp_path):
    over = {'num_workers': 1, 'log_interval': 5}
    a = run_training('a', 'a3c', 'ocm', 1, tmp_path / 'a', episodes=12, overrides=over,
                     progress=False)
    b = run_training('a', 'a3c', 'ocm', 1, tmp_path / 'b', episodes=12, overrides=over,
                     progress=False)

    def strip(rows):
        return [{k: v for k, v in r.items() if k != 'wall_time'} for r in rows]
    assert strip(read(a / 'metrics.csv')) == strip(read(b / 'metrics.csv'))


def test_interrupt_checkpoints_stops_workers_and_resumes(tmp_path):
    calls = {'n': 0}

    def should_stop():
        calls['n'] += 1
        return calls['n'] > 40  # polled in the main loop: stop soon after starting
    run_dir = tmp_path / 'run'
    with pytest.raises(TrainingInterrupted) as info:
        run_training('a', 'a3c', 'ocm', 2, run_dir, episodes=100_000, overrides=FAST,
                     progress=False, should_stop=should_stop)
    assert no_children()
    done = torch.load(info.value.checkpoint, weights_only=True)['runner']['episodes']
    assert len(read(run_dir / 'metrics.csv')) == done
    run_training('a', 'a3c', 'ocm', 2, run_dir, episodes=done + 5, overrides=FAST,
                 progress=False)
    rows = read(run_dir / 'metrics.csv')
    assert [int(r['episode']) for r in rows] == list(range(1, done + 6))
    assert no_children()


class BoomError(Exception):
    pass


def _failing_env():
    raise BoomError('env construction failed in the worker')


def test_worker_failure_raises_and_leaves_no_process(tmp_path):
    logger = RunLogger(tmp_path, tensorboard=False)
    runner = A3CRunner(_failing_env, 29, 3, A3CConfig(num_workers=2), logger, 0, 10)
    with pytest.raises(RuntimeError, match='env construction failed'):
        runner.run()
    logger.close()
    assert no_children()


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1])
def test_a3c_learns_task_a(tmp_path, seed):
    """Within the paper's 650-episode budget for A3C the greedy policy solves task a."""
    run = run_training('a', 'a3c', 'ocm', seed, tmp_path / 'run', episodes=650, progress=False)
    assert no_children()
    result = evaluate_checkpoint(run, episodes=50)
    assert result.success_rate >= 0.9, result
