"""stable-baselines3 peers on our abstract env: PPO and sb3-contrib MaskablePPO.

Both train on ``make_env(task, reward, flat=True)`` (Discrete(4 N)) with their *default*
hyperparameters, the same episode budget and seed as our runs, on one torch thread. An
:class:`EpisodeLogger` wrapper writes the run folder's ``metrics.csv`` in the format of
docs/architecture.md, so the experiment's metrics apply unchanged. The run folder gets
``config.yaml``, ``checkpoints/latest.zip`` (+ ``latest.json``, the episode count it holds),
``checkpoints/final.zip`` and ``DONE`` (written last, atomically). An interrupted peer run
resumes from ``latest.zip`` and truncates ``metrics.csv`` to the episodes the checkpoint saw.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
import json
import os
from pathlib import Path
import time

import gymnasium as gym
import numpy as np

from .metrics import GREEDY_EVAL_SEED, METRICS_COLUMNS

PEER_CLASSES = {'sb3_ppo': 'stable_baselines3:PPO', 'sb3_maskppo': 'sb3_contrib:MaskablePPO'}
"""Peer name -> 'module:Class'."""


@dataclass
class PeerConfig:
    """How a peer run is set up (everything else: the library's defaults)."""

    algo: str = 'sb3_ppo'
    """'sb3_ppo' or 'sb3_maskppo'."""
    task: str = 'a'
    """Task name."""
    reward: str = 'ocm'
    """'ocm' or 'linear'."""
    seed: int = 0
    """Seed of the model (torch, numpy) and of the env resets."""
    episodes: int = 300
    """Training episodes."""
    checkpoint_every: int = 1
    """Write checkpoints/latest.zip every this many rollouts."""
    deterministic_eval: bool = True
    """Greedy actions in the success-rate evaluation."""
    eval_interval: int = 0
    """Greedy evaluation every this many training episodes into ``evals.csv`` (0 = never);
    the same seeded episodes and file format as ocppo's (``ocm_learner.train``)."""
    eval_episodes: int = 100
    """Seeded episodes of each greedy evaluation."""
    eval_seed: int = GREEDY_EVAL_SEED
    """Seed of evaluation episode 0 (episode k: eval_seed + k)."""
    n_steps: int | None = None
    """Rollout length of the sb3 algorithm; None = the library's default (2048)."""


class EpisodeLogger(gym.Wrapper):
    """Append one metrics.csv row per finished episode (Monitor-like, our columns)."""

    def __init__(self, env, path: Path, episode: int = 0, global_step: int = 0,
                 wall_offset: float = 0.0):
        """Wrap ``env``; continue numbering after ``episode`` / ``global_step``."""
        super().__init__(env)
        self.path = Path(path)
        self.episode = episode
        self.global_step = global_step
        self.wall_offset = wall_offset
        self._t0 = time.time()
        self._ret = 0.0
        self._len = 0
        new = not self.path.exists()
        self._f = open(self.path, 'a', newline='')
        self._w = csv.writer(self._f)
        if new:
            self._w.writerow(METRICS_COLUMNS)
            self._f.flush()

    def wall_time(self) -> float:
        """Seconds of training so far, including the resumed part."""
        return self.wall_offset + time.time() - self._t0

    def reset(self, **kwargs):
        """Reset the episode accumulators."""
        self._ret, self._len = 0.0, 0
        return self.env.reset(**kwargs)

    def step(self, action):
        """Step and log the episode when it ends."""
        obs, r, term, trunc, info = self.env.step(action)
        self._ret += float(r)
        self._len += 1
        self.global_step += 1
        if term or trunc:
            self.episode += 1
            self._w.writerow([self.episode, self.global_step, f'{self._ret:.6g}', self._len,
                              int(bool(info.get('success', False))), f'{self.wall_time():.3f}'])
            self._f.flush()
        return obs, r, term, trunc, info

    def action_masks(self) -> np.ndarray:
        """The flat env's valid-action mask (for MaskablePPO)."""
        return np.asarray(self.env.get_wrapper_attr('action_masks')(), dtype=bool)

    def close(self):
        """Close the file and the env."""
        self._f.close()
        super().close()


def _peer_class(algo: str):
    """The sb3 algorithm class of a peer name."""
    import importlib
    mod, cls = PEER_CLASSES[algo].split(':')
    return getattr(importlib.import_module(mod), cls)


def _make_flat_env(task: str, reward: str):
    """The flat abstract env (imported lazily: the env package is someone else's)."""
    from ocm_learner.envs import make_env
    return make_env(task, reward=reward, flat=True)


def _truncate_metrics(path: Path, episodes: int) -> tuple[int, float]:
    """Keep the header and the first ``episodes`` rows; return (global_step, wall_time)."""
    if not path.exists():
        return 0, 0.0
    with open(path, newline='') as f:
        rows = list(csv.reader(f))
    header, body = rows[0], [r for r in rows[1:] if r and int(r[0]) <= episodes]
    tmp = path.with_suffix('.tmp')
    with open(tmp, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(body)
    os.replace(tmp, path)
    if not body:
        return 0, 0.0
    return int(body[-1][1]), float(body[-1][5])


class GreedyEvaluator:
    """Greedy success of an sb3 model on ``episodes`` seeded flat envs stepped in lockstep.

    Episode k is ``reset(seed=seed + k)``, the scenes of ``ocm_learner.algos.ocppo.
    greedy_success``; one batched ``predict`` per step (masks for MaskablePPO). The envs
    have their own generators, so an evaluation consumes none of the training's RNG.
    """

    def __init__(self, task: str, reward: str, masked: bool, episodes: int = 100,
                 seed: int = GREEDY_EVAL_SEED):
        """Build ``episodes`` flat envs of (task, reward)."""
        self.envs = [_make_flat_env(task, reward) for _ in range(int(episodes))]
        self.masked, self.seed = masked, int(seed)

    def success(self, model) -> float:
        """Fraction of the seeded episodes the greedy policy of ``model`` completes."""
        n = len(self.envs)
        obs = [e.reset(seed=self.seed + k)[0] for k, e in enumerate(self.envs)]
        active = list(range(n))
        success = np.zeros(n, dtype=bool)
        while active:
            kw = {}
            if self.masked:
                kw['action_masks'] = np.stack([np.asarray(
                    self.envs[k].get_wrapper_attr('action_masks')(), bool) for k in active])
            actions, _ = model.predict(np.stack([obs[k] for k in active]),
                                       deterministic=True, **kw)
            still = []
            for k, a in zip(active, np.asarray(actions).reshape(-1)):
                obs[k], _, term, trunc, info = self.envs[k].step(int(a))
                if term or trunc:
                    success[k] = bool(info.get('success', False))
                else:
                    still.append(k)
            active = still
        return float(success.mean())

    def close(self) -> None:
        """Close the envs."""
        for e in self.envs:
            e.close()


def _truncate_evals(path: Path, episodes: int) -> None:
    """Keep the header and the evaluations at or before ``episodes`` (resume)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines()
    keep = lines[:1] + [ln for ln in lines[1:] if ln and int(ln.split(',')[0]) <= episodes]
    path.write_text('\n'.join(keep) + '\n')


def train_peer(cfg: PeerConfig, run_dir: Path, progress: bool = False,
               should_stop=None) -> Path:
    """Train one peer run into ``run_dir`` (resumes; no-op if DONE exists).

    ``should_stop()`` returning True raises KeyboardInterrupt at the next env step; the run
    resumes from the last rollout's checkpoint.
    """
    from stable_baselines3.common.callbacks import BaseCallback
    import torch
    import yaml

    run_dir = Path(run_dir)
    if (run_dir / 'DONE').exists():
        return run_dir
    torch.set_num_threads(1)
    ckdir = run_dir / 'checkpoints'
    ckdir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'config.yaml').write_text(yaml.safe_dump(
        {'task': cfg.task, 'algo': cfg.algo, 'reward': cfg.reward, 'seed': cfg.seed,
         'episodes': cfg.episodes, 'library_defaults': cfg.n_steps is None,
         'n_steps': cfg.n_steps, 'eval_interval': cfg.eval_interval,
         'peer': PEER_CLASSES[cfg.algo]},
        sort_keys=False))
    metrics = run_dir / 'metrics.csv'
    cls = _peer_class(cfg.algo)
    evals = run_dir / 'evals.csv'
    latest, latest_meta = ckdir / 'latest.zip', ckdir / 'latest.json'
    next_eval = cfg.eval_interval
    if latest.exists() and latest_meta.exists():
        meta = json.loads(latest_meta.read_text())
        step, wall = _truncate_metrics(metrics, meta['episodes'])
        _truncate_evals(evals, meta['episodes'])
        if cfg.eval_interval > 0:
            next_eval = (meta['episodes'] // cfg.eval_interval + 1) * cfg.eval_interval
        env = EpisodeLogger(_make_flat_env(cfg.task, cfg.reward), metrics, meta['episodes'],
                            step, wall)
        model = cls.load(latest, env=env, device='cpu')
        model.set_random_seed(cfg.seed + 7919 * int(meta['episodes']))
        reset = False
    else:
        for stale in (metrics, evals):
            if stale.exists():
                stale.unlink()
        env = EpisodeLogger(_make_flat_env(cfg.task, cfg.reward), metrics)
        kwargs = {} if cfg.n_steps is None else {'n_steps': int(cfg.n_steps)}
        model = cls('MlpPolicy', env, seed=cfg.seed, device='cpu', verbose=0, **kwargs)
        reset = True
    evaluator = (GreedyEvaluator(cfg.task, cfg.reward, cfg.algo == 'sb3_maskppo',
                                 cfg.eval_episodes, cfg.eval_seed)
                 if cfg.eval_interval > 0 else None)

    def evaluate_now():
        new = not evals.exists()
        success = evaluator.success(model)
        with open(evals, 'a') as fh:
            if new:
                fh.write('episode,global_step,greedy_success\n')
            fh.write(f'{env.episode},{env.global_step},{success:.4f}\n')

    def save_latest():
        tmp = ckdir / 'latest.tmp.zip'
        model.save(tmp)
        os.replace(tmp, latest)
        from .runner import write_json_atomic
        write_json_atomic(latest_meta, {'episodes': env.episode, 'global_step': env.global_step,
                                        'num_timesteps': int(model.num_timesteps)})

    class _Stop(BaseCallback):
        """Stop at the episode budget; checkpoint after every rollout."""

        def __init__(self):
            super().__init__()
            self.rollouts = 0

        def _on_step(self) -> bool:
            nonlocal next_eval
            if should_stop is not None and should_stop():
                raise KeyboardInterrupt
            if evaluator is not None and env.episode >= next_eval:
                while next_eval <= env.episode:
                    next_eval += cfg.eval_interval
                evaluate_now()
            return env.episode < cfg.episodes

        def _on_rollout_end(self) -> None:
            self.rollouts += 1
            if self.rollouts % cfg.checkpoint_every == 0:
                save_latest()

    try:
        model.learn(total_timesteps=10**12, callback=_Stop(), reset_num_timesteps=reset,
                    progress_bar=False)
        save_latest()
    except KeyboardInterrupt:
        env.close()
        raise
    if evaluator is not None:
        last = evals.read_text().splitlines()[-1].split(',')[0] if evals.exists() else ''
        if last != str(env.episode):
            evaluate_now()  # the final weights, as ocppo's last evaluation
        evaluator.close()
    tmp = ckdir / 'final.tmp.zip'
    model.save(tmp)
    os.replace(tmp, ckdir / 'final.zip')
    env.close()
    _truncate_metrics(metrics, cfg.episodes)
    done_tmp = run_dir / '.DONE.tmp'
    done_tmp.write_text(f'{time.strftime("%Y-%m-%dT%H:%M:%S")}\n')
    os.replace(done_tmp, run_dir / 'DONE')
    return run_dir


def evaluate_peer(cfg: PeerConfig, run_dir: Path, episodes: int, seed: int) -> dict:
    """Success rate, mean reward and mean steps of ``final.zip`` on seeded episodes."""
    import torch
    torch.set_num_threads(1)
    cls = _peer_class(cfg.algo)
    env = _make_flat_env(cfg.task, cfg.reward)
    model = cls.load(Path(run_dir) / 'checkpoints' / 'final.zip', device='cpu')
    masked = cfg.algo == 'sb3_maskppo'
    succ, rets, lens = [], [], []
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        done, ret, n = False, 0.0, 0
        while not done:
            kw = {}
            if masked:
                kw['action_masks'] = np.asarray(env.get_wrapper_attr('action_masks')(), bool)
            action, _ = model.predict(obs, deterministic=cfg.deterministic_eval, **kw)
            obs, r, term, trunc, info = env.step(int(action))
            ret += float(r)
            n += 1
            done = term or trunc
        succ.append(bool(info.get('success', False)))
        rets.append(ret)
        lens.append(n)
    env.close()
    return {'success_rate': float(np.mean(succ)), 'mean_reward': float(np.mean(rets)),
            'mean_steps': float(np.mean(lens))}
