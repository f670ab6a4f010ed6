"""Programmatic training / evaluation API (used by `cli.py` and the experiment runner).

Stable API::

    run_training(task, algo, reward, seed, run_dir, episodes=None, overrides=None,
                 resume=True, progress=True, *, should_stop=None) -> Path
    evaluate_checkpoint(checkpoint, episodes=100, seed=10_000, backend='abstract',
                        deterministic=True) -> EvalResult

`run_training` writes the run folder of docs/architecture.md (config.yaml, metrics.csv,
updates.csv, checkpoints/latest.pt + final.pt, learning_curve.png, tb/, DONE last). With
`resume=True` a finished run (DONE present) returns at once and an unfinished one
continues from checkpoints/latest.pt on exactly the same curve (MAPPO / PPO; A3C
continues from the saved model). With `resume=False` the run folder's artefacts are
deleted first. Ctrl-C (SIGINT) or `should_stop()` returning True stops at the next update
boundary, writes checkpoints/latest.pt and raises `TrainingInterrupted` (a
KeyboardInterrupt); rerunning the same call resumes.
"""

import dataclasses
from dataclasses import dataclass, field
import functools
import math
import os
from pathlib import Path
import shutil
import signal
import threading

import numpy as np
import torch

from .algos.checkpoint import FORMAT_VERSION, load_checkpoint, save_checkpoint, to_plain
from .algos.config import (
    check_batch,
    config_from_dict,
    config_to_dict,
    DEFAULT_ALGO,
    default_rollout_steps,
    make_config,
    paper_episodes,
)
from .algos.logger import plot_learning_curve, RunLogger
from .policy import Policy
from .seeding import get_rng_state, seed_everything, set_rng_state

ALGOS = ('ocppo', 'mappo', 'ppo', 'a3c')
#: Learners over the object-token observation (`ocm_core.tokens`) and the joint actor.
TOKEN_ALGOS = ('ocppo',)
REWARDS = ('ocm', 'linear')
_BUDGET_KEYS = ('total_episodes', 'total_timesteps')
_ARTEFACTS = ('config.yaml', 'metrics.csv', 'updates.csv', 'checkpoints', 'tb',
              'learning_curve.png', 'DONE')


class ConfigError(ValueError):
    """Bad task / algo / reward / config key or value (the CLI exits with code 2)."""


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on request; checkpoints/latest.pt holds everything so far."""

    def __init__(self, run_dir: Path, checkpoint: Path, episodes: int):
        super().__init__(f'training interrupted after {episodes} episodes; checkpoint '
                         f'written to {checkpoint}; rerun the same command to resume')
        self.run_dir, self.checkpoint, self.episodes = run_dir, checkpoint, episodes


@dataclass
class EvalResult:
    """Outcome of `evaluate_checkpoint` over `episodes` seeded episodes."""

    success_rate: float
    """Fraction of episodes with info['success']."""
    mean_reward: float
    """Mean undiscounted episode reward."""
    std_reward: float
    """Standard deviation of the episode reward."""
    mean_steps: float
    """Mean episode length in decisions."""
    episodes: int
    """Number of evaluated episodes."""
    rewards: list = field(default_factory=list)
    """Per-episode rewards."""
    successes: list = field(default_factory=list)
    """Per-episode success flags."""


# -- environment construction (indirection so tests can substitute toy envs) ---------------
def _make_vec_env(task, num_envs, seed, reward, flat, backend, **kwargs):
    from . import envs

    return envs.make_vec_env(task, num_envs, seed, reward=reward, flat=flat, backend=backend,
                             **kwargs)


def _make_env(task, reward, flat, backend, **kwargs):
    from . import envs

    return envs.make_env(task, reward=reward, flat=flat, backend=backend, **kwargs)


def default_episodes(task: str, algo: str) -> int:
    """Episode budget when none is given: the paper's for the paper's learners; for the
    default learner `ocm_core.task.default_episodes(task)` when it exists (a budget that
    scales with the task's target members), else the paper's."""
    if algo in TOKEN_ALGOS:
        try:
            from ocm_core.task import default_episodes as task_default_episodes
            from ocm_core.task import load_task
        except ImportError:
            return paper_episodes(task, 'mappo')
        return int(task_default_episodes(load_task(task)))
    return paper_episodes(task, algo)


def _check_task(task: str) -> None:
    """Raise ConfigError when `task` cannot be loaded."""
    try:
        from ocm_core.task import load_task
    except ImportError:  # task module not available: env creation reports the problem
        return
    try:
        load_task(task)
    except Exception as err:  # noqa: BLE001 - any loader error means "bad task"
        raise ConfigError(f'unknown or invalid task {task!r}: {err}') from None


def resolve_config(task: str, algo: str | None, reward: str, episodes=None, overrides=None):
    """Validate the arguments and return the algorithm config (budget resolved).

    `algo` None is the default learner (`algos.config.DEFAULT_ALGO`, 'ocppo'); 'mappo'
    with no overrides is the paper's configuration."""
    algo = DEFAULT_ALGO if algo is None else algo
    if algo not in ALGOS:
        raise ConfigError(f'unknown algo {algo!r}; choose one of {", ".join(ALGOS)}')
    if reward not in REWARDS:
        raise ConfigError(f'unknown reward {reward!r}; choose one of {", ".join(REWARDS)}')
    _check_task(task)
    try:
        config = make_config(algo, overrides)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if episodes is not None:
        config.total_episodes = int(episodes)
    if config.total_episodes is None:
        config.total_episodes = default_episodes(task, algo)
    if config.total_episodes <= 0:
        raise ConfigError('the episode budget must be positive')
    if algo in TOKEN_ALGOS:
        from ocm_core.task import load_task

        loaded = load_task(task)
        if config.num_steps is None:
            config.num_steps = default_rollout_steps(loaded)  # whole episodes, see there
        if config.num_envs is None:
            config.num_envs = default_num_envs(loaded)
    try:
        check_batch(config)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    return config


def default_num_envs(task) -> int:
    """Parallel episodes of the default learner: 4 per member the target places relative
    to another (the objects to move), between 4 and 16. Short tasks learn in fewer
    episodes with small rollouts (b: 4); long ones need the batch (d: 12)."""
    moved = sum(1 for m in task.members[1:] if getattr(m, 'relative_to', None) is not None)
    return int(min(16, max(4, 4 * (moved or len(task.members) - 1))))


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f'.{path.name}.tmp.{os.getpid()}')
    with open(tmp, 'w') as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_config_yaml(run_dir: Path, meta: dict, config) -> None:
    import yaml

    data = dict(meta)
    data['config'] = config_to_dict(config)
    _write_text_atomic(run_dir / 'config.yaml', yaml.safe_dump(data, sort_keys=False))


class _StopFlag:
    """SIGINT -> flag (checked at update boundaries); a second Ctrl-C aborts at once, and
    later ones are ignored (a KeyboardInterrupt in the clean-up of the first would end
    the process by the signal)."""

    def __init__(self, extra=None, handle_signals: bool = True):
        self.requested = False
        self.extra = extra
        self.handle_signals = handle_signals
        self._previous = None
        self._raised = False

    def __enter__(self):
        if self.handle_signals and threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self._raised:
            return
        if self.requested:
            self._raised = True
            raise KeyboardInterrupt
        self.requested = True

    def __call__(self) -> bool:
        if not self.requested and self.extra is not None and self.extra():
            self.requested = True
        return self.requested

    def __exit__(self, exc_type, exc, _tb):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        if self._raised and exc is not None and not isinstance(exc, KeyboardInterrupt):
            # The second Ctrl-C's KeyboardInterrupt in disguise: raised inside code that
            # wraps what it catches (a lazy import's class body wraps it in RuntimeError,
            # "Error calling __set_name__ ..."). It is still the stop at once.
            raise KeyboardInterrupt from exc


def _space_sizes(vec) -> tuple[int, int]:
    """(obs_dim, n_objects) from a vector env's single spaces."""
    obs_dim = int(np.prod(vec.single_observation_space.shape))
    space = vec.single_action_space
    if hasattr(space, 'nvec'):
        return obs_dim, int(np.asarray(space.nvec).reshape(-1)[1])
    return obs_dim, int(space.n) // 4


def run_training(task: str, algo: str, reward: str, seed: int, run_dir, episodes=None,
                 overrides=None, resume: bool = True, progress: bool = True, *,
                 should_stop=None, make_vec_env=None, handle_signals: bool = True) -> Path:
    """Train `algo` on `task` with `reward` and `seed`, writing the run folder `run_dir`.

    Args:
        episodes: episode budget (default: config `total_episodes`, else the paper's; a
            resumed run keeps its checkpoint's budget unless one is given).
        overrides: config field -> value (strings are parsed like `--set` values).
        resume: continue from checkpoints/latest.pt (return at once when DONE exists);
            False deletes the folder's previous artefacts.
        progress: tqdm progress bar on stderr.
        should_stop: optional predicate polled at update boundaries; True acts like Ctrl-C.
        handle_signals: install the Ctrl-C handler (stop at the next update, a second
            Ctrl-C at once); False for a caller with its own (the learner node), whose
            ``should_stop`` then says when to stop.
        make_vec_env: optional ``factory(task, num_envs, seed, reward, flat, backend)`` of
            the MAPPO / PPO vector env (e.g. the learner node's envs over ROS); default
            `envs.make_vec_env`.

    Returns the run folder. Raises ConfigError for bad arguments and TrainingInterrupted
    after a requested stop (checkpoint written).
    """
    run_dir = Path(run_dir)
    algo = DEFAULT_ALGO if algo is None else algo
    config = resolve_config(task, algo, reward, episodes, overrides)
    ckpt_dir = run_dir / 'checkpoints'
    latest = ckpt_dir / 'latest.pt'
    if resume and (run_dir / 'DONE').exists():
        return run_dir
    if not resume:
        for name in _ARTEFACTS:
            path = run_dir / name
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    state = load_checkpoint(latest) if resume and latest.exists() else None
    meta = {'task': task, 'algo': algo, 'reward': reward, 'seed': int(seed)}
    if state is not None:
        for key, value in meta.items():
            if state[key] != value:
                raise ConfigError(f'{latest} was written for {key}={state[key]!r}, not '
                                  f'{value!r}; use another run dir or resume=False')
        try:
            saved = config_from_dict(algo, state['config'])
        except ValueError as err:
            raise ConfigError(f'{latest}: its config is not valid any more: {err}; use '
                              'another run dir or resume=False') from None
        # The run resumes with the config it was trained with. Overrides given again must
        # agree with it; the fields they leave out keep their saved values, also where
        # today's defaults differ (a default changed since the run began).
        given = set(overrides or {}) - set(_BUDGET_KEYS)
        diff = sorted(f.name for f in dataclasses.fields(saved) if f.name in given
                      and getattr(saved, f.name) != getattr(config, f.name))
        if diff:
            raise ConfigError(f'config differs from the checkpoint in {diff}; use another '
                              'run dir or resume=False')
        explicit = set(overrides or {}) | ({'total_episodes'} if episodes is not None else set())
        for key in _BUDGET_KEYS:  # a resumed run keeps its budget unless given a new one
            if key in explicit:
                setattr(saved, key, getattr(config, key))
        config = saved
    run_dir.mkdir(parents=True, exist_ok=True)
    _write_config_yaml(run_dir, meta, config)
    torch.set_num_threads(config.torch_threads)
    seed_everything(seed)
    counters = state['runner'] if state is not None else {}
    logger = RunLogger(run_dir, counters.get('episodes', 0), counters.get('updates', 0),
                       counters.get('global_step', 0))
    bar = _progress_bar(progress, config.total_episodes, counters.get('episodes', 0),
                        f'{algo} {reward} task {task} seed {seed}')
    # The factored actor and the joint actor (it decodes its own actions) take (skill, obj).
    flat = algo not in ('mappo', *TOKEN_ALGOS)
    vec = None
    # The flag holds through the clean-up too: a Ctrl-C there is taken, not raised.
    with _StopFlag(should_stop, handle_signals) as stop:
        try:
            if algo == 'a3c':
                # The workers' Policy decodes the flat actions: the env takes (skill, obj).
                probe = _make_env(task, reward, False, config.backend)
                obs_dim = int(np.prod(probe.observation_space.shape))
                n_objects = int(probe.action_space.nvec[1])
                probe.close()
                from .algos.a3c import A3CRunner

                runner = A3CRunner(
                    functools.partial(_make_env, task, reward, False, config.backend),
                    obs_dim, n_objects, config, logger, int(seed), config.total_episodes,
                    config.total_timesteps, bar.on_episode)
                if state is not None:
                    runner.load_learner_state(state['learner'])
                    runner.load_state_dict(state['runner'])

                def payload(status):
                    return _payload(meta, config, obs_dim, n_objects, runner.learner_state(),
                                    runner.state_dict(), status)

                status = runner.run(stop, lambda r: _save(logger, latest, payload('running')))
            else:
                from .algos.onpolicy import OnPolicyRunner

                if algo in TOKEN_ALGOS:
                    vec = (make_vec_env or _make_vec_env)(
                        task, config.num_envs, int(seed), reward, flat, config.backend,
                        vectorization=config.vectorization, observation='tokens')
                else:
                    vec = (make_vec_env or _make_vec_env)(task, config.num_envs, int(seed),
                                                          reward, flat, config.backend)
                obs_dim, n_objects = _space_sizes(vec)
                learner = make_learner(algo, obs_dim, n_objects, config)
                runner = OnPolicyRunner(learner, vec, config, logger, int(seed),
                                        config.total_episodes, config.total_timesteps,
                                        bar.on_episode)
                if state is not None:
                    learner.load_state_dict(state['learner'])
                    runner.load_state_dict(state['runner'])
                    set_rng_state(state['rng'])
                else:
                    runner.reset()

                selector = None
                if algo in TOKEN_ALGOS:
                    selector = _GreedySelector(task, reward, config, run_dir,
                                               state.get('selector') if state else None)

                def payload(status):
                    out = _payload(meta, config, obs_dim, n_objects, learner.state_dict(),
                                   runner.state_dict(), status)
                    if selector is not None:
                        out['selector'] = selector.state_dict()
                    return out

                def on_update(r):
                    if selector is not None:
                        selector.after_update(r, learner)
                    if r.updates % config.checkpoint_interval == 0:
                        _save(logger, latest, payload('running'))

                def should_stop():
                    return stop() or (selector is not None and selector.reached_stop)

                status = runner.run(should_stop, on_update)
                if status == 'interrupted' and selector is not None and selector.reached_stop \
                        and not stop():
                    status = 'done'  # stop_success reached: a finished run
            if status == 'interrupted':
                _save(logger, latest, payload('interrupted'))
                raise TrainingInterrupted(run_dir, latest, runner.episodes)
            final = payload('done')
            _save(logger, latest, final)
            if algo in TOKEN_ALGOS:
                selector.final(runner, learner)
                final = dict(final, learner=selector.best_learner_state(learner))
            save_checkpoint(ckpt_dir / 'final.pt', final)
        finally:
            bar.close()
            logger.close()
            if vec is not None:
                vec.close()
    plot_learning_curve(run_dir, f'{algo.upper()} + {reward}, task {task}, seed {seed}')
    _write_text_atomic(run_dir / 'DONE', f'episodes: {runner.episodes}\n'
                       f'global_step: {runner.global_step}\n')
    return run_dir


class _GreedySelector:
    """Greedy evaluation every `eval_interval` episodes; keeps the best weights (the
    final checkpoint's learner) and writes evals.csv (episode, success). Ties go to the
    later evaluation (more training at the same greedy success)."""

    def __init__(self, task, reward, config, run_dir: Path, state=None):
        self.task, self.reward, self.cfg = task, reward, config
        self.path = Path(run_dir) / 'evals.csv'
        state = state or {}
        self.next_eval = int(state.get('next_eval', config.eval_interval))
        self.best_success = float(state.get('best_success', -1.0))
        self.best_episode = int(state.get('best_episode', -1))
        self.best_state = state.get('best_state')
        self.reached_stop = bool(state.get('reached_stop', False))
        self.evaluator = None
        if not state and self.path.exists():
            self.path.unlink()

    def state_dict(self) -> dict:
        return {'next_eval': self.next_eval, 'best_success': self.best_success,
                'best_episode': self.best_episode, 'best_state': self.best_state,
                'reached_stop': self.reached_stop}

    def _evaluate(self, runner, learner) -> None:
        if self.evaluator is None:  # built at the first evaluation, then reused
            from .algos.ocppo import BatchedGreedyEvaluator

            self.evaluator = BatchedGreedyEvaluator(
                self.task, self.cfg.eval_episodes, self.cfg.eval_seed, self.reward,
                self.cfg.mask_actions)
        success = self.evaluator.success(learner.actor)
        new = not self.path.exists()
        with open(self.path, 'a') as fh:
            if new:
                fh.write('episode,global_step,greedy_success\n')
            fh.write(f'{runner.episodes},{runner.global_step},{success:.4f}\n')
        if success >= self.best_success:
            self.best_success, self.best_episode = success, runner.episodes
            self.best_state = {k: {n: t.clone() for n, t in getattr(learner, k).state_dict()
                                   .items()} for k in ('actor', 'critic')}
        stop_at = self.cfg.stop_success
        if stop_at is not None and success >= stop_at:
            self.reached_stop = True

    def after_update(self, runner, learner) -> None:
        if self.cfg.eval_interval <= 0 or runner.episodes < self.next_eval:
            return
        while self.next_eval <= runner.episodes:
            self.next_eval += self.cfg.eval_interval
        self._evaluate(runner, learner)

    def final(self, runner, learner) -> None:
        """Evaluate the last weights too (unless just evaluated)."""
        if self.cfg.eval_interval > 0 and self.best_episode != runner.episodes:
            self._evaluate(runner, learner)

    def best_learner_state(self, learner) -> dict:
        """The learner state of the final checkpoint: the best greedy weights."""
        state = learner.state_dict()
        if self.best_state is not None:
            state = dict(state, actor=self.best_state['actor'], critic=self.best_state['critic'])
        return state


def _payload(meta, config, obs_dim, n_objects, learner_state, runner_state, status) -> dict:
    return {
        'format': FORMAT_VERSION, **meta, 'config': config_to_dict(config),
        'obs_dim': obs_dim, 'n_objects': n_objects, 'status': status,
        'learner': learner_state, 'runner': to_plain_tree(runner_state),
        'rng': get_rng_state(),
    }


def to_plain_tree(state: dict) -> dict:
    """Runner state with tensors kept and everything else made plain."""
    return {k: v if isinstance(v, torch.Tensor) else to_plain(v) for k, v in state.items()}


def _save(logger, path: Path, payload: dict) -> None:
    logger.flush()  # the CSVs on disk must cover at least what the checkpoint counts
    save_checkpoint(path, payload)


class _Bar:
    def __init__(self, bar):
        self.bar = bar
        self.recent = []

    def on_episode(self, row) -> None:
        self.recent = (self.recent + [(row['episode_reward'], row['success'])])[-50:]
        if self.bar is not None:
            self.bar.update(1)
            if row['episode'] % 10 == 0:
                r, s = np.mean(self.recent, 0)
                self.bar.set_postfix(reward=f'{r:.2f}', success=f'{s:.2f}')

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _progress_bar(enabled: bool, total: int, initial: int, desc: str) -> _Bar:
    if not enabled:
        return _Bar(None)
    from tqdm.auto import tqdm

    tqdm.monitor_interval = 0  # no monitor thread: A3C forks this process
    return _Bar(tqdm(total=total, initial=initial, desc=desc, unit='ep', dynamic_ncols=True))


# -- evaluation ------------------------------------------------------------------------------
def _resolve_checkpoint(path) -> Path:
    path = Path(path)
    if path.is_dir():
        for cand in (path / 'checkpoints' / 'final.pt', path / 'checkpoints' / 'latest.pt',
                     path / 'final.pt', path / 'latest.pt'):
            if cand.exists():
                return cand
    if not path.exists():
        raise FileNotFoundError(f'no checkpoint at {path}')
    return path


def make_learner(algo: str, obs_dim: int, n_objects: int, config):
    """The on-policy learner of `algo`: 'mappo' = MAPPO (PPO with the factored actor),
    'ppo' = PPO with the flat actor over all S * N (skill, object) pairs."""
    from .algos.mappo import MAPPO
    from .algos.networks import make_actor
    from .algos.ppo import PPO

    if algo == 'mappo':
        return MAPPO(obs_dim, n_objects, config)
    if algo == 'ppo':
        return PPO(make_actor(False, obs_dim, n_objects, tuple(config.hidden_sizes),
                              config.activation), config)
    if algo == 'ocppo':
        from .algos.ocppo import ObjectCentricPPO

        return ObjectCentricPPO(n_objects, config)
    raise ConfigError(f'{algo!r} is not an on-policy PPO learner')


def load_policy(checkpoint):
    """(actor module, checkpoint dict) of a checkpoint file or run folder.

    The actor is the one `algo` trains: factored for 'mappo', flat for 'ppo' and 'a3c'.
    ``Policy.from_checkpoint(*load_policy(path))`` is the policy that acts on the env.
    """
    from .algos.networks import make_actor

    ckpt = load_checkpoint(_resolve_checkpoint(checkpoint))
    cfg = ckpt['config']
    if ckpt['algo'] in TOKEN_ALGOS:
        from .algos.ocppo import make_actor as make_token_actor

        actor = make_token_actor(ckpt['n_objects'], cfg)
    else:
        actor = make_actor(ckpt['algo'] == 'mappo', ckpt['obs_dim'], ckpt['n_objects'],
                           tuple(cfg['hidden_sizes']), cfg['activation'])
    actor.load_state_dict(ckpt['learner']['actor'])
    actor.eval()
    return actor, ckpt


def evaluate_checkpoint(checkpoint, episodes: int = 100, seed: int = 10_000,
                        backend: str = 'abstract', deterministic: bool = True) -> EvalResult:
    """Run the checkpoint's policy for `episodes` episodes, episode k reset with seed + k.

    `checkpoint` is a .pt file or a run folder (final.pt, else latest.pt). The policy acts
    greedily (argmax) when `deterministic`, else samples (seeded by `seed`).
    """
    from ocm_core.backend import backend_factories

    backends = sorted(backend_factories())
    if backend not in backends:
        raise ConfigError(f'unknown env backend {backend!r}; choose one of {backends}')
    actor, ckpt = load_policy(checkpoint)
    policy = Policy.from_checkpoint(actor, ckpt)
    env = _make_env(ckpt['task'], ckpt['reward'], False, backend,
                    **({'observation': 'tokens'} if ckpt['algo'] in TOKEN_ALGOS else {}))
    gen_state = torch.get_rng_state()
    torch.manual_seed(seed)
    rewards, steps, successes = [], [], []
    try:
        for k in range(episodes):
            obs, info = env.reset(seed=seed + k)
            total, n, done = 0.0, 0, False
            while not done:
                obs, r, term, trunc, info = env.step(policy.act(obs, info, deterministic))
                total += float(r)
                n += 1
                done = bool(term or trunc)
            rewards.append(total)
            steps.append(n)
            successes.append(bool(info.get('success', False)))
    finally:
        env.close()
        torch.set_rng_state(gen_state)
    return EvalResult(
        success_rate=float(np.mean(successes)) if successes else math.nan,
        mean_reward=float(np.mean(rewards)) if rewards else math.nan,
        std_reward=float(np.std(rewards)) if rewards else math.nan,
        mean_steps=float(np.mean(steps)) if steps else math.nan,
        episodes=len(rewards), rewards=rewards, successes=successes)
