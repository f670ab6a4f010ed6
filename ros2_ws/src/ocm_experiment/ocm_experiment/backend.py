"""The experiment's default backend: our learners, the sb3 peers and the reference returns.

Interface (see :mod:`ocm_experiment.runner`): ``train(spec, run_dir, progress)``,
``evaluate(spec, run_dir, episodes, seed) -> dict``, ``reference_returns(task, reward,
episodes, seed) -> dict`` and ``cores(spec) -> int``. Everything heavy is imported lazily,
inside the child process that needs it.
"""

from __future__ import annotations

from pathlib import Path

from .grid import GREEDY_EVAL_INTERVAL, PEERS, RunSpec


def _one_thread() -> None:
    """torch on one intra-op thread (one process per core)."""
    import torch
    torch.set_num_threads(1)


def cores(spec: RunSpec) -> int:
    """Cores a run occupies: A3C's worker processes, else 1."""
    if spec.algo != 'a3c':
        return 1
    from ocm_learner.algos.config import make_config
    cfg = make_config('a3c', spec.overrides_dict)
    return max(1, int(cfg.num_workers))


def _peer_config(spec: RunSpec):
    """PeerConfig of a peer spec."""
    from .peers import PeerConfig
    ov = spec.overrides_dict
    return PeerConfig(algo=spec.algo, task=spec.task, reward=spec.reward, seed=spec.seed,
                      episodes=spec.episodes, n_steps=ov.get('n_steps'),
                      eval_interval=int(ov.get('eval_interval', GREEDY_EVAL_INTERVAL)))


def train(spec: RunSpec, run_dir: Path, progress: bool = False, should_stop=None) -> None:
    """Train ``spec`` into ``run_dir`` (resumes from the run's checkpoint).

    ``should_stop()`` returning True makes our learners checkpoint at the next update and
    raise ``TrainingInterrupted`` (a KeyboardInterrupt); peers raise KeyboardInterrupt at the
    next step and resume from their last rollout's checkpoint.
    """
    _one_thread()
    if spec.algo in PEERS:
        from .peers import train_peer
        train_peer(_peer_config(spec), run_dir, progress, should_stop=should_stop)
        return
    from ocm_learner.train import run_training
    run_training(spec.task, spec.algo, spec.reward, spec.seed, Path(run_dir),
                 episodes=spec.episodes, overrides=spec.overrides_dict or None, resume=True,
                 progress=progress, should_stop=should_stop)


def evaluate(spec: RunSpec, run_dir: Path, episodes: int, seed: int) -> dict:
    """Evaluate the final policy of a finished run on ``episodes`` seeded episodes."""
    _one_thread()
    if spec.algo in PEERS:
        from .peers import evaluate_peer
        return evaluate_peer(_peer_config(spec), run_dir, episodes, seed)
    from ocm_learner.train import evaluate_checkpoint
    ck = Path(run_dir) / 'checkpoints' / 'final.pt'
    res = evaluate_checkpoint(ck, episodes=episodes, seed=seed, backend='abstract')
    return {'success_rate': float(res.success_rate), 'mean_reward': float(res.mean_reward),
            'mean_steps': float(res.mean_steps)}


def reference_returns(task: str, reward: str, episodes: int, seed: int) -> dict:
    """Random-policy and optimal-plan returns of (task, reward) on the same seeded episodes.

    Both come from :mod:`ocm_learner.rollouts` (the one definition of the optimal plan and of
    the uniformly random, unmasked policy), over ``reset(seed=seed + i)``, i < ``episodes``.
    """
    from ocm_learner import rollouts
    seeds = range(seed, seed + episodes)
    rnd = rollouts.random_policy_return(task, reward=reward, episodes=episodes, seed=seed)
    opt = rollouts.plan_return(task, reward=reward, seeds=seeds)
    return {'task': task, 'reward': reward, 'random_return': float(rnd),
            'optimal_return': float(opt), 'episodes': episodes, 'seed': seed}
