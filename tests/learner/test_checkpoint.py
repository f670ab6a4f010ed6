"""Checkpoints: weights_only-loadable, atomic, and the RNG states round-trip."""

import pickle
import random

import numpy as np
import pytest
import torch

from ocm_learner.algos import checkpoint as ckpt_mod
from ocm_learner.algos.checkpoint import load_checkpoint, save_checkpoint, to_plain
from ocm_learner.seeding import get_rng_state, seed_everything, set_rng_state
from ocm_learner.train import evaluate_checkpoint, run_training

FAST = {'num_steps': 20, 'update_epochs': 1, 'critic_epochs': 1}


@pytest.mark.parametrize('algo', ['mappo', 'ppo'])
def test_run_checkpoint_is_weights_only_loadable(tmp_path, algo):
    run = run_training('a', algo, 'ocm', 0, tmp_path / 'run', episodes=6, overrides=FAST,
                       progress=False)
    for name in ('latest.pt', 'final.pt'):
        data = torch.load(run / 'checkpoints' / name, weights_only=True)
        assert data['algo'] == algo and data['status'] == 'done'
        assert data['runner']['episodes'] == 6
        assert 'actor' in data['learner'] and 'actor_opt' in data['learner']
        assert isinstance(data['runner']['env_states'], list)
    res = evaluate_checkpoint(run / 'checkpoints' / 'final.pt', episodes=3)
    assert res.episodes == 3 and 0.0 <= res.success_rate <= 1.0


def test_crash_mid_write_keeps_the_old_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / 'latest.pt'
    save_checkpoint(path, {'value': torch.tensor([1.0]), 'n': 1})

    def crashing_save(obj, fh, *args, **kwargs):
        fh.write(b'half a checkpoint')
        raise OSError('disk full')

    monkeypatch.setattr(ckpt_mod.torch, 'save', crashing_save)
    with pytest.raises(OSError, match='disk full'):
        save_checkpoint(path, {'value': torch.tensor([2.0]), 'n': 2})
    monkeypatch.undo()
    assert load_checkpoint(path)['n'] == 1
    assert [p.name for p in tmp_path.iterdir()] == ['latest.pt']  # no tmp file left


def test_non_plain_payload_is_rejected_by_weights_only(tmp_path):
    """The loader really is weights_only: a pickled object would not load."""
    path = tmp_path / 'bad.pt'
    save_checkpoint(path, {'array': np.zeros(3, dtype=np.float64)})
    with pytest.raises(pickle.UnpicklingError):
        load_checkpoint(path)
    save_checkpoint(path, {'array': to_plain(np.zeros(3))})
    assert load_checkpoint(path)['array'] == [0.0, 0.0, 0.0]


def test_rng_state_round_trip_through_weights_only(tmp_path):
    seed_everything(7)
    state = get_rng_state()
    save_checkpoint(tmp_path / 'rng.pt', {'rng': state})
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    seed_everything(99)
    set_rng_state(load_checkpoint(tmp_path / 'rng.pt')['rng'])
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected


def test_a_resumed_run_keeps_updates_csv_rectangular_after_a_column_was_added(tmp_path):
    """updates.csv of a run begun before `hindsight_transitions` existed: on resume its
    kept rows get an empty cell, so the header and every row have the same width (a
    DictReader gave None for the new column on the old rows)."""
    import csv

    from ocm_learner.algos.logger import RunLogger, UPDATE_COLUMNS

    old_columns = UPDATE_COLUMNS[:-1]
    with open(tmp_path / 'updates.csv', 'w', newline='') as fh:
        writer = csv.writer(fh)
        writer.writerow(old_columns)
        for k in range(3):
            writer.writerow([k + 1] + ['0.5'] * (len(old_columns) - 1))
    logger = RunLogger(tmp_path, updates_done=2, tensorboard=False)
    logger.update({c: 1.0 for c in UPDATE_COLUMNS})
    logger.close()
    with open(tmp_path / 'updates.csv', newline='') as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == list(UPDATE_COLUMNS)
    assert [len(r) for r in rows] == [len(UPDATE_COLUMNS)] * 4
    assert [r[-1] for r in rows[1:]] == ['', '', '1.0']
