"""A policy trained in the abstract env runs unchanged in physics (`evaluate --env physics`)."""
from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


@pytest.mark.timeout(600)
def test_policy_trained_in_the_abstract_env_solves_task_a_in_physics(tmp_path):
    from ocm_learner.cli import main as learner_main
    from ocm_learner.train import evaluate_checkpoint

    run = tmp_path / 'a_mappo'
    assert learner_main(['train', '--task', 'a', '--algo', 'mappo', '--seed', '0',
                         '--run-dir', str(run), '--quiet']) == 0
    abstract = evaluate_checkpoint(run, episodes=20, seed=500)
    physics = evaluate_checkpoint(run, episodes=3, seed=500, backend='physics')
    assert abstract.success_rate >= 0.9
    assert physics.success_rate == 1.0, physics
    # The same seeds give the same initial scenes, so the returns agree closely.
    assert physics.mean_reward == pytest.approx(
        sum(abstract.rewards[:3]) / 3, abs=1.0)
    assert learner_main(['evaluate', '--checkpoint', str(run), '--episodes', '2',
                         '--env', 'physics']) == 0
