"""It learns, and what it learned holds in physics: MAPPO trained in the abstract env on a
four-block tower (tests/sim/tasks/tower4.yaml: task d without its distractors) builds the
tower on the simulated UR5, zero-shot.

Issue 11: with the old model, the last block hanging from the cup over blue counted as
placed, so an abstract success did not have to be a physical one.
"""
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

TOWER = Path(__file__).parent / 'tasks' / 'tower4.yaml'
#: Masking and GAE (the experiment's 'combined' improvement): the tower in a test budget.
OVERRIDES = {'mask_actions': True, 'advantage': 'gae'}


@pytest.mark.timeout(1200)
def test_mappo_learns_the_tower_and_the_policy_builds_it_in_physics(tmp_path):
    from ocm_learner.train import evaluate_checkpoint, run_training

    run = run_training(str(TOWER), 'mappo', 'ocm', 0, tmp_path / 'tower', episodes=3000,
                       overrides=OVERRIDES, progress=False)
    abstract = evaluate_checkpoint(run, episodes=50, seed=3000)
    assert abstract.success_rate >= 0.95, abstract
    assert abstract.mean_steps == pytest.approx(6.0, abs=0.5)   # pick / place x3
    physics = evaluate_checkpoint(run, episodes=5, seed=3000, backend='physics')
    assert physics.success_rate == 1.0, physics
    # Same seeds, same initial scenes: the physical returns follow the abstract ones.
    np.testing.assert_allclose(physics.rewards, abstract.rewards[:5], atol=1.5)
