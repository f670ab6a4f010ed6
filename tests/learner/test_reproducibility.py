"""Same seed -> identical curves; an interrupted + resumed run continues the same curve."""

import csv

import pytest

from ocm_learner.train import run_training, TrainingInterrupted

# Small, fast settings: task a episodes are 40 steps, 4 envs x 20 steps = 2 episodes / update.
FAST = {'num_steps': 20, 'update_epochs': 2, 'critic_epochs': 2, 'checkpoint_interval': 1000}
VOLATILE = {'wall_time', 'steps_per_second'}


def rows(path):
    """CSV rows without the timing columns (which legitimately differ)."""
    with open(path, newline='') as fh:
        return [{k: v for k, v in r.items() if k not in VOLATILE} for r in csv.DictReader(fh)]


def stop_after(updates):
    calls = {'n': 0}

    def should_stop():
        calls['n'] += 1
        return calls['n'] > updates
    return should_stop


@pytest.mark.parametrize('algo,extra', [
    ('mappo', {}),
    ('ppo', {'advantage': 'gae', 'mask_actions': True}),
])
def test_same_seed_identical_metrics(tmp_path, algo, extra):
    over = {**FAST, **extra}
    a = run_training('a', algo, 'ocm', 3, tmp_path / 'a', episodes=24, overrides=over,
                     progress=False)
    b = run_training('a', algo, 'ocm', 3, tmp_path / 'b', episodes=24, overrides=over,
                     progress=False)
    c = run_training('a', algo, 'ocm', 4, tmp_path / 'c', episodes=24, overrides=over,
                     progress=False)
    assert len(rows(a / 'metrics.csv')) == 24
    assert rows(a / 'metrics.csv') == rows(b / 'metrics.csv')
    assert rows(a / 'updates.csv') == rows(b / 'updates.csv')
    assert rows(a / 'metrics.csv') != rows(c / 'metrics.csv')  # the seed matters


@pytest.mark.parametrize('algo,extra', [
    ('mappo', {}),
    ('mappo', {'advantage': 'gae', 'mask_actions': True, 'anneal_lr': True}),
    ('ppo', {}),
])
def test_resume_continues_the_same_curve(tmp_path, algo, extra):
    over = {**FAST, **extra}
    straight = run_training('a', algo, 'linear', 5, tmp_path / 'straight', episodes=30,
                            overrides=over, progress=False)
    run_dir = tmp_path / 'resumed'
    with pytest.raises(TrainingInterrupted) as info:
        run_training('a', algo, 'linear', 5, run_dir, episodes=30, overrides=over,
                     progress=False, should_stop=stop_after(7))
    assert info.value.checkpoint.exists() and not (run_dir / 'DONE').exists()
    assert 0 < len(rows(run_dir / 'metrics.csv')) < 30
    run_training('a', algo, 'linear', 5, run_dir, episodes=30, overrides=over, progress=False)
    assert (run_dir / 'DONE').exists()
    assert rows(run_dir / 'metrics.csv') == rows(straight / 'metrics.csv')
    assert rows(run_dir / 'updates.csv') == rows(straight / 'updates.csv')


def test_rows_after_last_checkpoint_are_regenerated(tmp_path):
    """A hard kill leaves CSV rows newer than latest.pt; resume truncates and redoes them."""
    over = {**FAST, 'checkpoint_interval': 3}
    straight = run_training('a', 'mappo', 'ocm', 6, tmp_path / 's', episodes=26, overrides=over,
                            progress=False)
    run_dir = tmp_path / 'r'
    with pytest.raises(TrainingInterrupted):
        run_training('a', 'mappo', 'ocm', 6, run_dir, episodes=26, overrides=over,
                     progress=False, should_stop=stop_after(5))
    # simulate a crash: rewind latest.pt to the update-3 checkpoint after more rows exist
    import shutil

    from ocm_learner.algos.checkpoint import load_checkpoint, save_checkpoint

    ckpt = load_checkpoint(run_dir / 'checkpoints' / 'latest.pt')
    assert ckpt['runner']['updates'] == 5
    shutil.rmtree(run_dir / 'checkpoints')
    early = tmp_path / 'early'
    with pytest.raises(TrainingInterrupted):
        run_training('a', 'mappo', 'ocm', 6, early, episodes=26, overrides=over,
                     progress=False, should_stop=stop_after(3))
    save_checkpoint(run_dir / 'checkpoints' / 'latest.pt',
                    load_checkpoint(early / 'checkpoints' / 'latest.pt'))
    run_training('a', 'mappo', 'ocm', 6, run_dir, episodes=26, overrides=over, progress=False)
    assert rows(run_dir / 'metrics.csv') == rows(straight / 'metrics.csv')


def test_resume_keeps_the_budget_unless_given(tmp_path):
    run_dir = tmp_path / 'run'
    with pytest.raises(TrainingInterrupted):
        run_training('a', 'ppo', 'ocm', 0, run_dir, episodes=10, overrides=FAST,
                     progress=False, should_stop=stop_after(1))
    run_training('a', 'ppo', 'ocm', 0, run_dir, progress=False)  # no budget: keep 10
    assert len(rows(run_dir / 'metrics.csv')) == 10


def test_a_run_resumes_with_its_own_config_when_a_default_changed_since(tmp_path):
    """A run begun before a default changed (here target_kl, None until 2026-12-25),
    resumed with the overrides it was started with: it goes on with its saved value.
    It was refused ("config differs from the checkpoint in ['target_kl']"), so every
    unfinished row of a rerun `ocm experiment --eval-every N` failed after an upgrade.
    An override that contradicts the checkpoint is still refused."""
    import yaml

    from ocm_learner.train import ConfigError, run_training

    run = tmp_path / 'run'
    calls = []

    def stop_after_two_updates():
        calls.append(1)
        return len(calls) > 2

    started = {'eval_interval': 10, 'target_kl': None}
    with pytest.raises(TrainingInterrupted):
        run_training('b', 'ocppo', 'ocm', 0, run, episodes=40, overrides=started,
                     progress=False, should_stop=stop_after_two_updates,
                     handle_signals=False)
    run_training('b', 'ocppo', 'ocm', 0, run, episodes=40, overrides={'eval_interval': 10},
                 progress=False)
    saved = yaml.safe_load((run / 'config.yaml').read_text())
    assert saved['config']['target_kl'] is None and (run / 'DONE').exists()
    (run / 'DONE').unlink()
    with pytest.raises(ConfigError, match='eval_interval'):
        run_training('b', 'ocppo', 'ocm', 0, run, episodes=40,
                     overrides={'eval_interval': 20}, progress=False)
