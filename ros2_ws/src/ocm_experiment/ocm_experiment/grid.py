"""The experiment grid: which runs make up Table 1 and Figures 6-8, and the paper's numbers.

A run is one (task, algorithm, reward, variant, seed). Its *method key* (everything but the
seed) names a table row: ``'<task>/<algo>-<reward>'`` for the paper's setting,
``'<task>/<algo>-<reward>+<variant>'`` for a MAPPO improvement row, ``'<task>/ocppo-ocm'``
for the default learner's improvement row (issue 12), and ``'<task>/sb3_ppo-<reward>'``
/ ``'<task>/sb3_maskppo-<reward>'`` for the stable-baselines3 peers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import fnmatch

TASKS = ('a', 'b', 'c', 'd')
"""Tasks of section V.B."""

REWARDS = ('ocm', 'linear')
"""Reward functions compared in section V.C."""

PEERS = ('sb3_ppo', 'sb3_maskppo')
"""stable-baselines3 PPO and sb3-contrib MaskablePPO on the flat action (``--peers``)."""

PAPER_ALGOS = {'a': ('mappo', 'ppo', 'a3c'), 'b': ('mappo',), 'c': ('mappo',), 'd': ('mappo',)}
"""Algorithms of the paper's grid per task."""

PAPER_BUDGETS = {
    'a': {'mappo': 300, 'ppo': 450, 'a3c': 650},
    'b': {'mappo': 900},
    'c': {'mappo': 5000},
    'd': {'mappo': 10000},
}
"""Training episodes per run as in section V.C (Figures 6 and 7)."""

PAPER_TABLE1 = {
    ('b', 'mappo', 'ocm'): (494.8, -6.96),
    ('b', 'mappo', 'linear'): (752.2, -10.13),
    ('c', 'mappo', 'ocm'): (3097.0, -139.8),
    ('c', 'mappo', 'linear'): (4433.0, -195.7),
    ('d', 'mappo', 'ocm'): (7374.0, -378.2),
    ('d', 'mappo', 'linear'): (9126.0, -517.2),
    ('a', 'mappo', 'ocm'): (88.0, 34.99),
    ('a', 'mappo', 'linear'): (262.6, 22.94),
    ('a', 'ppo', 'ocm'): (266.8, 8.25),
    ('a', 'ppo', 'linear'): (399.8, -15.43),
    ('a', 'a3c', 'ocm'): (432.8, 5.10),
    ('a', 'a3c', 'linear'): (734.4, -22.05),
}
"""Table 1: (learning time in episodes, average reward); each the mean of 5 runs."""

PAPER_FIG8_STD = {('a', 'mappo', 'ocm'): (12.14, 0.75)}
"""Figure 8: (std of learning time, std of average reward); the only stds the text gives."""

PAPER_RUNS = 5
"""Runs per cell in the paper."""

IMPROVEMENTS = {
    'mask': {'mask_actions': True},
    'gae': {'advantage': 'gae'},
    'combined': {'advantage': 'gae', 'mask_actions': True},
    'tuned': {'advantage': 'gae', 'num_steps': 16},
}
"""Our improvements as learner-config overrides (ocm_learner.algos.config), run as extra
MAPPO rows next to the paper's rows, never in place of them. 'combined' stacks masking and GAE.
'tuned' is one hand-picked setting, not the result of a search: GAE and 4x more frequent
updates (16 steps per env per rollout = 64 decisions instead of 256), chosen after seeing
that our A3C, which updates every 10 steps, learns task a fastest (docs/experiment.md)."""

IMPROVEMENT_ALGOS = ('mappo',)
"""Algorithms that get improvement rows."""

LEARNER_ROWS = {'ocppo': ('ocm',)}
"""New learners (not in the paper) -> rewards: one improvement row per task with the
learner's own defaults (``ocm_learner.algos.config``), e.g. ``'c/ocppo-ocm'``. They are
improvement rows, never paper rows; their budget is :func:`default_budget`."""

GREEDY_EVAL_INTERVAL = 25
"""Training episodes between greedy evaluations (``evals.csv``) of ocppo (its
``eval_interval`` default) and of the peers; the resolution of "episodes to 95%"."""

IMPROVEMENT_REWARDS = ('ocm',)
"""Rewards that get improvement rows (the paper's recommended OCM)."""


@dataclass(frozen=True)
class RunSpec:
    """One training run of the grid."""

    task: str
    """Task name (a, b, c, d or a task file path)."""
    algo: str
    """'mappo', 'ppo', 'a3c' (ocm_learner.train) or 'sb3_ppo', 'sb3_maskppo' (peers)."""
    reward: str
    """'ocm' or 'linear'."""
    seed: int
    """Seed of random, numpy, torch and the env."""
    episodes: int
    """Training episodes."""
    variant: str = ''
    """'' for the paper's setting, else an ``IMPROVEMENTS`` key."""
    overrides: tuple = field(default=())
    """Config overrides as sorted (key, value) pairs (hashable)."""

    @property
    def group(self) -> str:
        """'paper', 'improvement' or 'peer'."""
        if self.algo in PEERS:
            return 'peer'
        return 'improvement' if self.variant or self.algo in LEARNER_ROWS else 'paper'

    @property
    def method(self) -> str:
        """Method key (table row), e.g. ``'a/mappo-ocm'`` or ``'b/mappo-ocm+gae'``."""
        key = f'{self.task}/{self.algo}-{self.reward}'
        return f'{key}+{self.variant}' if self.variant else key

    @property
    def run_id(self) -> str:
        """Relative run folder, e.g. ``'a/mappo-ocm/seed0'``."""
        return f'{self.method}/seed{self.seed}'

    @property
    def overrides_dict(self) -> dict:
        """``overrides`` as a dict."""
        return dict(self.overrides)


def default_budget(task: str) -> int:
    """The default learner's budget of a task: ``ocm_core.task.default_episodes`` (1,000
    episodes per target member besides the reference: a and b 1,000, c 5,000, d 3,000),
    the budget ``ocm train --algo ocppo`` uses (``ocm_learner.train.default_episodes``)."""
    from ocm_core.task import default_episodes
    return int(default_episodes(task))


def budget(task: str, algo: str, scale: float = 1.0, episodes: int | None = None) -> int:
    """Episodes for (task, algo): ``episodes`` if given, else the budget x ``scale``.

    The paper's algorithms and their improvement rows (``algo='mappo'``) use the paper's
    budget; the new learners (``LEARNER_ROWS``) and the peers, which are compared with
    them, use :func:`default_budget`.
    """
    if episodes is not None:
        return max(1, int(episodes))
    if algo in LEARNER_ROWS or algo in PEERS:
        return max(1, int(round(default_budget(task) * scale)))
    per_task = PAPER_BUDGETS.get(task, {'mappo': 1000})
    base = per_task.get(algo, per_task['mappo'])
    return max(1, int(round(base * scale)))


def _matches(method: str, only: list[str] | None) -> bool:
    """True if no filter or the method key matches one of the fnmatch patterns."""
    if not only:
        return True
    return any(fnmatch.fnmatchcase(method, p) or p == method.split('/')[0] for p in only)


def build_grid(tasks=TASKS, seeds: int = PAPER_RUNS, seed_base: int = 0,
               budget_scale: float = 1.0, episodes: int | None = None,
               only: list[str] | None = None, peers: bool = False,
               improvements: bool = False,
               peer_overrides: dict | None = None,
               learner_overrides: dict | None = None) -> list[RunSpec]:
    """All runs of the experiment, in a stable order (paper rows, improvements, peers).

    ``improvements`` adds the MAPPO improvement rows and the new learners' rows
    (``LEARNER_ROWS``). ``only`` is a list of fnmatch patterns on the method key
    (``'a/*'``, ``'*-ocm'``, ``'b/mappo-linear'``); a run is kept if any pattern matches.
    ``peer_overrides``: sb3 constructor settings of the peers (e.g. ``{'n_steps': 256}``);
    none = the libraries' defaults. ``learner_overrides``: config overrides of the new
    learners' rows (e.g. ``{'eval_interval': 5}``); none = their defaults.
    """
    specs: list[RunSpec] = []
    seed_list = range(seed_base, seed_base + seeds)

    def add(task, algo, reward, variant='', overrides=None):
        method_eps = budget(task, 'mappo' if variant else algo, budget_scale, episodes)
        for s in seed_list:
            spec = RunSpec(task, algo, reward, s, method_eps, variant,
                           tuple(sorted((overrides or {}).items())))
            if _matches(spec.method, only):
                specs.append(spec)

    for task in tasks:
        for algo in PAPER_ALGOS.get(task, ('mappo',)):
            for reward in REWARDS:
                add(task, algo, reward)
    if improvements:
        for task in tasks:
            for algo in IMPROVEMENT_ALGOS:
                if algo not in PAPER_ALGOS.get(task, ('mappo',)):
                    continue
                for reward in IMPROVEMENT_REWARDS:
                    for name, ov in IMPROVEMENTS.items():
                        add(task, algo, reward, name, ov)
        for task in tasks:
            for algo, rewards in LEARNER_ROWS.items():
                for reward in rewards:
                    add(task, algo, reward, overrides=learner_overrides)
    if peers:
        for task in tasks:
            for algo in PEERS:
                for reward in REWARDS:
                    add(task, algo, reward, overrides=peer_overrides)
    return specs


def paper_value(method: str) -> tuple[float, float] | None:
    """Table 1 (learning time, average reward) of a paper-setting method key, else None."""
    task, rest = method.split('/', 1)
    if '+' in rest:
        return None
    algo, reward = rest.rsplit('-', 1)
    return PAPER_TABLE1.get((task, algo, reward))
