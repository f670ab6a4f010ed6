"""One dataclass config per learner (OCPPO, the default; MAPPO, PPO, A3C).

Every field is an `ocm_core.fields.doc_field`: its description (and, where it applies,
its accepted choices) is in the field's metadata, read the same way as the ROS node
configs; `describe(cls)` returns the descriptions for `--set` help and docs.

The defaults are the paper's algorithm (section IV, Algorithm 1): Monte-Carlo advantages
(`advantage='paper_mc'`, eq. 11), the clipped objective (13)-(14), M actor epochs then B
critic epochs, no action masking; plus the usual PPO hygiene (Adam, minibatches,
advantage normalisation, gradient clipping, an entropy bonus) which the paper does not
specify. The refinements (`advantage='gae'`, `mask_actions=True`, `clip_vloss=True`,
`anneal_lr=True`) are opt-in so the paper's setting stays reproducible: `mappo` with its
defaults IS the paper configuration.

`OCPPOConfig` is the default learner of `ocm train` (issue 12): object tokens, a
permutation-equivariant joint (skill, object) actor, masks, GAE, value normalisation and
greedy-success checkpoint selection (`algos.ocppo`, docs/learners.md).
"""

import dataclasses
from dataclasses import dataclass
import math
import typing

from ocm_core.fields import Bound, doc_field, field_docs
from ocm_core.limits import clip_text, MAX_SEED

# Episode budgets of the paper (section V.C): task b 900, c 5000, d 10000; task a 300
# MAPPO / 450 PPO / 650 A3C. Used when neither `episodes` nor `total_episodes` is given.
PAPER_EPISODES = {
    ('a', 'mappo'): 300,
    ('a', 'ppo'): 450,
    ('a', 'a3c'): 650,
    'b': 900,
    'c': 5000,
    'd': 10000,
}
DEFAULT_EPISODES = 1000


def paper_episodes(task: str, algo: str) -> int:
    """Episode budget the paper used for `task` and `algo` (1000 for unknown tasks)."""
    task = str(task).removeprefix('task_')
    return PAPER_EPISODES.get((task, algo), PAPER_EPISODES.get(task, DEFAULT_EPISODES))


@dataclass
class MAPPOConfig:
    """Manipulation-set PPO (the paper's MAPPO): factored (skill, object) actor."""

    learning_rate: float = doc_field(1e-3, 'Adam step size of the actor.')
    critic_learning_rate: float | None = doc_field(
        None, 'Adam step size of the critic; None means the same as `learning_rate`.')
    anneal_lr: bool = doc_field(
        False, 'Refinement: decay both step sizes linearly to 0 over the episode budget.')
    gamma: float = doc_field(0.99, 'Discount factor of the returns.')
    advantage: str = doc_field(
        'paper_mc',
        "'paper_mc': A_t = discounted return - V(s_t) (eq. 11); 'gae': GAE(gamma, lambda).",
        choices=('paper_mc', 'gae'))
    gae_lambda: float = doc_field(
        0.95, "GAE lambda (only with advantage='gae'; lambda=1 equals 'paper_mc').")
    num_envs: int = doc_field(4, 'Parallel environments of the vector env used for rollouts.')
    num_steps: int = doc_field(
        32, 'Steps per environment per rollout (T of Algorithm 1 is num_envs * num_steps).')
    update_epochs: int = doc_field(4, 'M of Algorithm 1: actor epochs over each rollout.')
    critic_epochs: int = doc_field(
        4, 'B of Algorithm 1: critic epochs over each rollout (a separate loop after the actor).')
    num_minibatches: int = doc_field(
        4, "Minibatches per epoch (1 = full-batch gradient as in the paper's sums).")
    clip_coef: float = doc_field(0.2, 'epsilon of the clipped surrogate (eq. 13).')
    norm_adv: bool = doc_field(True, 'Normalise advantages per minibatch (zero mean, unit std).')
    ent_coef: float = doc_field(
        0.05,
        'Entropy bonus coefficient of the actor loss (0 = the literal eq. 13; 0.01 let task b '
        'collapse onto `move` for 1 seed in 3).')
    vf_coef: float = doc_field(0.5, 'Scale of the critic loss 0.5 * (G - V)^2.')
    clip_vloss: bool = doc_field(
        False, 'Refinement: clip the value update around the rollout values (PPO2 style).')
    max_grad_norm: float = doc_field(0.5, 'Global gradient-norm clip per network (<= 0 disables).')
    target_kl: float | None = doc_field(
        None, 'Stop the actor epochs early when approx_kl exceeds this (None = never).')
    mask_actions: bool = doc_field(
        False,
        "Refinement: mask invalid (skill, object) pairs with the env's info['action_mask'].")
    hidden_sizes: tuple[int, ...] = doc_field(
        (64, 64), 'Hidden layer widths of the actor torso and of the critic.')
    activation: str = doc_field(
        'tanh', "Hidden activation: 'tanh' or 'relu'.", choices=('tanh', 'relu'))
    total_episodes: int | None = doc_field(
        None, "Episode budget; None = the paper's budget for the task (see PAPER_EPISODES).")
    total_timesteps: int | None = doc_field(
        None, 'Optional extra budget in environment steps (stop at whichever comes first).')
    checkpoint_interval: int = doc_field(
        10, 'Write checkpoints/latest.pt every this many updates (and at the end / on Ctrl-C).')
    torch_threads: int = doc_field(
        1, 'torch.set_num_threads for the run (the machines are shared).')
    backend: str = doc_field(
        'abstract', "Training environment: 'abstract' (virtual env) or 'physics'.",
        choices=('abstract', 'physics'))


@dataclass
class PPOConfig(MAPPOConfig):
    """PPO baseline: the same learner over the flat Discrete(4 N) action (one softmax)."""


@dataclass
class A3CConfig:
    """A3C baseline: asynchronous Hogwild workers with n-step returns, flat action."""

    learning_rate: float = doc_field(1e-3, 'Step size of the shared Adam optimiser.')
    gamma: float = doc_field(0.99, 'Discount factor of the n-step returns.')
    num_workers: int = doc_field(
        2, 'Worker processes updating the shared parameters asynchronously.')
    num_steps: int = doc_field(
        10, 'n of the n-step returns: steps per worker update (bootstrap with V after n).')
    ent_coef: float = doc_field(0.01, 'Entropy bonus coefficient.')
    vf_coef: float = doc_field(0.5, 'Scale of the critic loss.')
    max_grad_norm: float = doc_field(
        5.0, "Gradient-norm clip of each worker's gradient (<= 0 disables).")
    mask_actions: bool = doc_field(
        False, "Refinement: mask invalid actions with the env's action mask.")
    hidden_sizes: tuple[int, ...] = doc_field((64, 64), 'Hidden layer widths of actor and critic.')
    activation: str = doc_field(
        'tanh', "Hidden activation: 'tanh' or 'relu'.", choices=('tanh', 'relu'))
    total_episodes: int | None = doc_field(
        None, "Episode budget (all workers together); None = the paper's budget.")
    total_timesteps: int | None = doc_field(
        None, 'Optional budget in environment steps (all workers together).')
    log_interval: int = doc_field(20, 'Worker updates averaged into one row of updates.csv.')
    checkpoint_interval: float = doc_field(
        30.0, 'Seconds between checkpoints/latest.pt writes (and at the end / on Ctrl-C).')
    start_method: str = doc_field(
        'fork', "torch.multiprocessing start method ('fork' is fast on Linux; 'spawn' is safer).",
        choices=('fork', 'spawn', 'forkserver'))
    torch_threads: int = doc_field(1, 'torch threads per process.')
    backend: str = doc_field(
        'abstract', "Training environment: 'abstract' or 'physics'.",
        choices=('abstract', 'physics'))


@dataclass
class OCPPOConfig:
    """Object-centric PPO (`algos.ocppo`), the default learner: token observation,
    set encoder, joint "skill on object" head, masks, GAE, value normalisation."""

    learning_rate: float = doc_field(
        3e-3, 'Adam step size of the actor (1e-3 needed about 1.5x the episodes on b and d).')
    critic_learning_rate: float | None = doc_field(
        None, 'Adam step size of the critic; None means the same as `learning_rate`.')
    anneal_lr: bool = doc_field(
        False, 'Decay both step sizes linearly to 0 over the episode budget.')
    gamma: float = doc_field(0.99, 'Discount factor of the returns.')
    advantage: str = doc_field(
        'gae', "'gae': GAE(gamma, lambda) (default); 'paper_mc': return - V (eq. 11).",
        choices=('paper_mc', 'gae'))
    gae_lambda: float = doc_field(
        0.7, 'GAE lambda (0.95 before 2026-12-25: task b, seeds 0-39, a median 21 episodes '
        'to 95% greedy success against 12 at 0.7; c and d alike or better; '
        'docs/learners.md).')
    num_envs: int | None = doc_field(
        None, 'Parallel episodes of the (batched) vector env used for rollouts; None = 4 per '
        'object the target places relative to another (task b: 4, c and d: 12), at most 16.')
    num_steps: int | None = doc_field(
        None, "Steps per environment per rollout; None = `default_rollout_steps(task)`: the "
        "task's max_steps when episodes end on success (whole episodes), half of it when "
        'they do not (task a); values bootstrap the rest.')
    update_epochs: int = doc_field(
        8, 'Epochs over each rollout; each minibatch steps the actor and the critic.')
    num_minibatches: int = doc_field(
        2, 'Minibatches per epoch (2 learned as fast as 4 per episode, at less wall time).')
    clip_coef: float = doc_field(0.2, 'epsilon of the clipped surrogate (eq. 13).')
    norm_adv: bool = doc_field(True, 'Normalise advantages per minibatch (zero mean, unit std).')
    ent_coef: float = doc_field(0.01, 'Entropy bonus coefficient of the actor loss.')
    vf_coef: float = doc_field(0.5, 'Scale of the critic loss 0.5 * (G - V)^2.')
    clip_vloss: bool = doc_field(
        False, 'Clip the value update around the rollout values (PPO2 style).')
    max_grad_norm: float = doc_field(0.5, 'Global gradient-norm clip per network (<= 0 disables).')
    target_kl: float | None = doc_field(
        0.05, "Stop the actor epochs of an update when an epoch's mean approx_kl exceeds "
        'this (None = never). Without it, once every episode of a rollout succeeded alike, '
        'the normalised advantages were noise and one update could move the policy far '
        '(task b, seed 118: approx_kl 0.96, greedy success 1.0 -> 0.0 for good).')
    mask_actions: bool = doc_field(
        True, "Mask the actions the rules refuse (env info['action_mask'], "
        'ocm_core.markov); arm_init is one action.')
    value_norm: bool = doc_field(
        True, 'Critic learns returns normalised by a running mean / std of the targets.')
    hidden_size: int = doc_field(64, 'Width H of the token encoder, heads and critic.')
    encoder: str = doc_field(
        'deepsets', "'deepsets' (shared token MLP, mean + max pooling) or 'attention' (plus "
        'one residual self-attention layer over the tokens).',
        choices=('deepsets', 'attention'))
    activation: str = doc_field(
        'relu', "Hidden activation: 'tanh' or 'relu'.", choices=('tanh', 'relu'))
    actor_absolute_positions: bool = doc_field(
        False, "Give the actor the cell-frame columns of the observation (the objects' "
        'positions, the EE pose); off, it decides from the rest (types, residuals to the '
        'target, to_held_target, flags), which is the same in a shifted scene. The critic '
        'always sees them. Task b, seeds 0-19: 39 episodes to 95% greedy (median) off, '
        '122 on.')
    hindsight: bool = doc_field(
        True, 'Hindsight relabelling by object identity (algos.hindsight): each update also '
        'learns from the stretches of the rollout that end in a success once objects of '
        "one class are renamed (the green block on the blue one is task b's yellow cube "
        'on the red one). Needs the raw states of the env (`state_arrays`: the batched '
        'and the sync envs of make_vec_env, any backend, the ROS graph included); on '
        'tasks whose target holds the EE or that do not end on success (task a) nothing '
        'is relabelled.')
    eval_interval: int = doc_field(
        25, 'Greedy evaluation every this many training episodes (0 = never; then the '
        'final weights are the final checkpoint).')
    eval_episodes: int = doc_field(
        100, 'Seeded episodes of each greedy evaluation (batched abstract env).')
    eval_seed: int = doc_field(
        10_000, 'Seed of evaluation episode 0 (episode k: eval_seed + k, as `ocm evaluate`).')
    stop_success: float | None = doc_field(
        None, 'Stop training once a greedy evaluation reaches this success rate '
        '(None = train the whole budget).')
    total_episodes: int | None = doc_field(
        None, "Episode budget; None = the task's default budget.")
    total_timesteps: int | None = doc_field(
        None, 'Optional extra budget in environment steps (stop at whichever comes first).')
    checkpoint_interval: int = doc_field(
        10, 'Write checkpoints/latest.pt every this many updates (and at the end / on Ctrl-C).')
    torch_threads: int = doc_field(
        1, 'torch.set_num_threads for the run (the machines are shared).')
    backend: str = doc_field(
        'abstract', "Training environment: 'abstract' (virtual env) or 'physics'.",
        choices=('abstract', 'physics'))
    vectorization: str = doc_field(
        'batched', "'batched' (numpy-batched abstract env, fast) or 'sync' (gymnasium "
        'SyncVectorEnv over ManipulationEnv; any backend).', choices=('batched', 'sync'))


def default_rollout_steps(task) -> int:
    """Steps per environment per rollout of the default learner for a loaded task
    (`ocm_core.task` model with `max_steps` and `terminate_on_success`).

    The rule is about how often the learner updates per training episode. When episodes end
    on success (b, c, d), a rollout of `max_steps` steps holds whole episodes, so the early
    steps' returns come from rewards actually received rather than from a critic that has
    not learned yet, and as the policy improves its episodes get shorter and the same
    rollout holds several of them: updates per episode grow by themselves. When episodes do
    not end on success (task a: reach the pose and hold it, earning r_final each step) every
    episode runs to `max_steps` however good the policy is, and once it is learned the rest
    of the episode is the same hold step again; whole-episode rollouts would leave it one
    update per `num_envs` episodes forever. Its rollouts are half an episode (values
    bootstrap the rest): twice the updates per episode (task a, 3 seeds: median 12 episodes
    to 95% greedy against 28 with whole episodes). Half-episode rollouts on a terminating
    task (d) learned much slower, which is why the rule depends on termination and not on
    the task's length.
    """
    steps = int(task.max_steps)
    if getattr(task, 'terminate_on_success', True):
        return steps
    return max(1, steps // 2)


CONFIGS = {'ocppo': OCPPOConfig, 'mappo': MAPPOConfig, 'ppo': PPOConfig, 'a3c': A3CConfig}

#: The algorithm `ocm train` uses when none is given; 'mappo' is the paper configuration.
DEFAULT_ALGO = 'ocppo'
PAPER_ALGO = 'mappo'


#: The accepted range of each numeric field of every learner config, by its standard name
#: (one table: the configs share their names). A value outside it is refused when the
#: config is made, with the range, instead of failing deep inside training (num_steps=0
#: was a reshape traceback) or training on nonsense (gamma=2, a hidden layer of width 0).
BOUNDS = {
    'learning_rate': Bound(0.0, 1.0, low_open=True),
    'critic_learning_rate': Bound(0.0, 1.0, low_open=True),
    'gamma': Bound(0.0, 1.0),
    'gae_lambda': Bound(0.0, 1.0),
    'num_envs': Bound(1, 256),
    'num_steps': Bound(1, 100_000),
    'update_epochs': Bound(1, 1_000),
    'critic_epochs': Bound(1, 1_000),
    'num_minibatches': Bound(1, 100_000),
    'clip_coef': Bound(0.0, 10.0, low_open=True),
    'ent_coef': Bound(0.0, 10.0),
    'vf_coef': Bound(0.0, 100.0),
    'max_grad_norm': Bound(None, 1e6),
    'target_kl': Bound(0.0, 100.0, low_open=True),
    'hidden_size': Bound(1, 4_096),
    'hidden_sizes': Bound(1, 4_096),  # each layer; 1 to MAX_HIDDEN_LAYERS of them
    'eval_interval': Bound(0, 10**6),  # 0: never evaluate
    'eval_episodes': Bound(1, 100_000),
    'eval_seed': Bound(0, MAX_SEED - 100_000),  # + the episode index stays a seed
    'stop_success': Bound(0.0, 1.0),
    'total_episodes': Bound(1, 10**9),
    'total_timesteps': Bound(1, 10**12),
    'checkpoint_interval': Bound(0.0, 10**6, low_open=True),
    'torch_threads': Bound(1, 256),
    'num_workers': Bound(1, 64),
    'log_interval': Bound(1, 10**6),
}
MAX_HIDDEN_LAYERS = 16


def check_batch(config) -> None:
    """Refuse more minibatches than rollout samples (each would be empty). Called once
    ``num_envs`` and ``num_steps`` are known (`train.resolve_config`)."""
    minibatches = getattr(config, 'num_minibatches', None)
    envs, steps = getattr(config, 'num_envs', None), getattr(config, 'num_steps', None)
    if None not in (minibatches, envs, steps) and minibatches > envs * steps:
        raise ValueError(f"'num_minibatches' ({minibatches}) exceeds the rollout's "
                         f'num_envs * num_steps = {envs * steps} samples')


def describe(cls) -> dict[str, str]:
    """Field name -> description (the `doc_field` metadata), in field order."""
    return field_docs(cls)


def coerce_value(name: str, kind, value):
    """Convert `value` (possibly a CLI string) to the annotated type of field `name`."""
    if isinstance(value, str):
        import yaml  # yaml parses 'true', 'null', '[64, 64]' the way users expect

        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise ValueError(f'bad value for {name!r}: {err}') from None
    origin = typing.get_origin(kind)
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if value is None:
        if type(None) in typing.get_args(kind):
            return None
        raise ValueError(f'{name!r} may not be null')
    if origin is tuple or kind is tuple:
        if not isinstance(value, (list, tuple)):
            value = [value]
        if not 1 <= len(value) <= MAX_HIDDEN_LAYERS:
            raise ValueError(f'{name!r} expects 1 to {MAX_HIDDEN_LAYERS} values, got '
                             f'{clip_text(value)}')
        # Each element by the integer rule: 64.9 is refused, not truncated to 64.
        return tuple(coerce_value(f'{name}[{i}]', int, v) for i, v in enumerate(value))
    base = args[0] if args else kind
    if base is bool:
        if not isinstance(value, bool):
            raise ValueError(f'{name!r} expects true/false, got {value!r}')
        return value
    if base in (int, float):
        if isinstance(value, str):
            # YAML 1.1 (PyYAML) reads '1e-3' (no dot) as a string.
            try:
                value = float(value)
            except (ValueError, OverflowError):
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f'{name!r} expects a number, got {clip_text(value)}')
        try:
            finite = math.isfinite(value)
        except OverflowError:  # an int too large for a float
            finite = False
        if not finite or (base is int and isinstance(value, float) and abs(value) > 2**53):
            raise ValueError(f'{name!r} expects a finite number of a sane size, got '
                             f'{clip_text(value)}')
        if base is int and float(value) != int(value):
            raise ValueError(f'{name!r} expects an integer, got {value!r}')
        return base(value)
    if base is str:
        return str(value)
    return value


def parse_assignments(items, what: str = '--set') -> dict[str, str]:
    """``key=value`` strings (``--set`` of the command lines, the learner node's
    ``overrides``) as a dict of stripped keys to values; `make_config` reads the values.
    ValueError naming ``what`` for an item without ``=`` or a key, or a key given twice
    (which of the two was meant cannot be guessed)."""
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = str(item).partition('=')
        key = key.strip()
        if not sep or not key:
            raise ValueError(f'{what} expects key=value, got {clip_text(item)}')
        if key in out:
            raise ValueError(f'{what}: {clip_text(key)} is given twice')
        out[key] = value.strip()
    return out


def make_config(algo: str, overrides: dict | None = None):
    """Build the config of `algo` with `overrides` (name -> value or string) applied.

    Raises ValueError naming the bad key (with the valid ones) or the bad value.
    """
    if algo not in CONFIGS:
        raise ValueError(f'unknown algo {algo!r}; choose one of {sorted(CONFIGS)}')
    cls = CONFIGS[algo]
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for key, value in (overrides or {}).items():
        if key not in fields:
            raise ValueError(f'unknown config key {key!r} for {algo}; valid keys: '
                             + ', '.join(fields))
        values[key] = coerce_value(key, hints[key], value)
        bound = BOUNDS.get(key)
        if bound is not None and values[key] is not None:
            for item in (values[key] if isinstance(values[key], tuple) else (values[key],)):
                bound.check(key, item)
        choices = fields[key].metadata.get('choices')
        if choices is not None and values[key] not in choices:
            raise ValueError(f'{key!r} must be one of {choices}, got {values[key]!r}')
    return cls(**values)


def config_to_dict(config) -> dict:
    """Plain-python dict of a config (tuples become lists: YAML and weights_only safe)."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out[f.name] = list(value) if isinstance(value, tuple) else value
    return out


#: Fields added to a config after runs were saved with it -> the value that run had,
#: per algorithm: a saved config without the field is read with it, so a run resumes as
#: it was trained (its checkpoint's actor saw the cell frame; no hindsight) instead of
#: with today's defaults.
LEGACY_DEFAULTS = {'ocppo': {'actor_absolute_positions': True, 'hindsight': False}}


def config_from_dict(algo: str, data: dict):
    """Inverse of `config_to_dict` (ignores unknown keys from older versions; fields the
    saved config predates get their `LEGACY_DEFAULTS` value)."""
    cls = CONFIGS[algo]
    names = {f.name for f in dataclasses.fields(cls)}
    values = {**LEGACY_DEFAULTS.get(algo, {}), **data}
    return make_config(algo, {k: v for k, v in values.items() if k in names})


__all__ = [
    'A3CConfig', 'BOUNDS', 'Bound', 'CONFIGS', 'DEFAULT_ALGO', 'LEGACY_DEFAULTS',
    'MAPPOConfig', 'OCPPOConfig',
    'PAPER_ALGO', 'PAPER_EPISODES', 'PPOConfig', 'check_batch', 'coerce_value',
    'config_from_dict', 'config_to_dict', 'default_rollout_steps', 'describe', 'make_config',
    'paper_episodes', 'parse_assignments',
]
