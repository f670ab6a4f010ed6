"""Training in process on the physics backend (`--set backend=physics --set
vectorization=sync`): checkpoints are written and a resume goes on, with hindsight
relabelling over the measured scenes."""

import csv

import pytest

pytestmark = pytest.mark.slow


def _rows(path):
    with open(path, newline='') as fh:
        return list(csv.DictReader(fh))


def test_the_default_learner_trains_and_resumes_on_the_physics_backend(tmp_path):
    """The first checkpoint used to fail: the physics world cannot be saved with it
    (NotImplementedError from get_state). Now the checkpoint holds no env state, and a
    resume starts new episodes and says so."""
    from ocm_learner.train import run_training

    overrides = {'backend': 'physics', 'vectorization': 'sync', 'num_envs': 1,
                 'num_steps': 6, 'eval_interval': 0, 'checkpoint_interval': 1}
    run = tmp_path / 'run'
    run_training('b', 'ocppo', 'ocm', 0, run, episodes=1, overrides=overrides,
                 resume=False, progress=False)
    assert (run / 'DONE').exists() and (run / 'checkpoints' / 'latest.pt').exists()
    updates = _rows(run / 'updates.csv')
    assert updates and all(u['hindsight_transitions'] != '' for u in updates)
    (run / 'DONE').unlink()  # as if stopped before the end: resume for one more episode
    with pytest.warns(RuntimeWarning, match='resumes with new episodes'):
        run_training('b', 'ocppo', 'ocm', 0, run, episodes=2, overrides=overrides,
                     resume=True, progress=False)
    assert len(_rows(run / 'metrics.csv')) == 2
