"""Command line of ``ocm experiment`` / ``python -m ocm_experiment``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import shlex
import sys
import time

from ocm_core.limits import clip_text

from . import grid
from .metrics import EVAL_EPISODES, RANDOM_EPISODES
from .runner import (
    check_specs,
    core_budget,
    DEFAULT_BACKEND,
    is_complete,
    run_grid,
    spec_conflict,
    SpecMismatchError,
)

#: Largest greedy-evaluation interval (episodes) the options take: the learners' bound.
MAX_EVAL_INTERVAL = 1_000_000


def _eval_interval(text: str) -> int:
    """An evaluation interval in episodes, 0..MAX_EVAL_INTERVAL (argparse type): refused
    here, with the option's name, rather than later in every run's child process."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expects a whole number of episodes, got {text!r:.40}') from None
    if not 0 <= value <= MAX_EVAL_INTERVAL:
        raise argparse.ArgumentTypeError(f'must be 0..{MAX_EVAL_INTERVAL}, got {value}')
    return value


def build_parser(prog: str = 'ocm experiment') -> argparse.ArgumentParser:
    """The argument parser of the experiment command."""
    p = argparse.ArgumentParser(
        prog=prog, description=(
            'Reproduce Table 1 and Figures 6-8 of Liu et al. 2020 on the abstract env: '
            'tasks b, c, d with MAPPO and task a with MAPPO, PPO, A3C, each with the OCM and '
            'the linear reward, over several seeds; resumable (rerun to continue).'))
    p.add_argument('--results', type=Path, default=Path('results/experiment'),
                   help='results folder (default: %(default)s)')
    p.add_argument('--seeds', type=int, default=grid.PAPER_RUNS,
                   help='seeds per method (default: %(default)s, as the paper)')
    p.add_argument('--seed-base', type=int, default=0, help='first seed (default: 0)')
    p.add_argument('--tasks', default='a,b,c,d', help='comma-separated tasks (default: a,b,c,d)')
    p.add_argument('--only', default='',
                   help="comma-separated fnmatch patterns on method keys, e.g. 'a/*', "
                        "'*-ocm', 'b/mappo-linear' (default: all)")
    p.add_argument('--budget-scale', type=float, default=1.0,
                   help="multiply the paper's episode budgets (b 900, c 5000, d 10000; "
                        'a 300/450/650 for MAPPO/PPO/A3C) by this (default: 1)')
    p.add_argument('--episodes', type=int, default=None,
                   help='use this episode budget for every run (overrides --budget-scale)')
    p.add_argument('--peers', action='store_true',
                   help='add stable-baselines3 PPO and sb3-contrib MaskablePPO rows')
    p.add_argument('--peer-n-steps', type=int, default=None,
                   help="rollout length of the peers (default: the libraries' 2048)")
    p.add_argument('--eval-every', type=_eval_interval, default=None,
                   help='greedy evaluation of the ocppo rows and of the peers every this '
                        "many training episodes: the resolution of 'episodes to 95%%' "
                        f'(default: {grid.GREEDY_EVAL_INTERVAL})')
    p.add_argument('--peer-eval-every', type=_eval_interval, default=None,
                   help='greedy evaluation of the peers only every this many training '
                        'episodes (default: --eval-every; 0 = never)')
    p.add_argument('--improvements', action='store_true',
                   help='add our improvement rows: MAPPO+OCM with masking, GAE, combined, '
                        'tuned, and the default learner ocppo+OCM on every task')
    p.add_argument('--workers', type=int, default=None,
                   help=f'core budget (default: min(2, os.cpu_count()) = {core_budget()})')
    p.add_argument('--eval-episodes', type=int, default=EVAL_EPISODES,
                   help='seeded evaluation episodes of the final policy (default: %(default)s)')
    p.add_argument('--random-episodes', type=int, default=RANDOM_EPISODES,
                   help='seeded episodes for the random / optimal reference returns '
                        '(default: %(default)s)')
    p.add_argument('--dry-run', action='store_true', help='list the runs and exit')
    p.add_argument('--report-only', action='store_true',
                   help='do not train; rebuild the report from the finished runs')
    p.add_argument('--no-plots', action='store_true', help='skip the figures')
    p.add_argument('--backend', default=DEFAULT_BACKEND, help=argparse.SUPPRESS)
    return p


def _split(s: str) -> list[str]:
    """Comma-separated list without empties."""
    return [x.strip() for x in s.split(',') if x.strip()]


def _peer_overrides(args) -> dict | None:
    """sb3 settings of the peer rows from ``--peer-n-steps`` / ``--peer-eval-every`` /
    ``--eval-every``."""
    ov = {}
    if args.peer_n_steps is not None:
        ov['n_steps'] = args.peer_n_steps
    every = args.peer_eval_every if args.peer_eval_every is not None else args.eval_every
    if every is not None:
        ov['eval_interval'] = every
    return ov or None


def _learner_overrides(args) -> dict | None:
    """Config overrides of the new learners' rows (ocppo) from ``--eval-every``."""
    return None if args.eval_every is None else {'eval_interval': args.eval_every}


def experiment_main(argv: list[str] | None = None) -> int:
    """Run the experiment; returns 0 (all runs complete), 1 (failures) or 130 (interrupted)."""
    args = build_parser().parse_args(argv)
    argv_list = sys.argv[1:] if argv is None else list(argv)
    command = 'ocm experiment ' + shlex.join(argv_list)
    specs = grid.build_grid(
        tasks=_split(args.tasks), seeds=args.seeds, seed_base=args.seed_base,
        budget_scale=args.budget_scale, episodes=args.episodes, only=_split(args.only) or None,
        peers=args.peers, improvements=args.improvements,
        peer_overrides=_peer_overrides(args), learner_overrides=_learner_overrides(args))
    if not specs:
        print('no runs match the filters', file=sys.stderr)
        return 2
    if os.path.lexists(args.results) and not os.path.isdir(args.results):
        print(f'ocm experiment: --results {clip_text(str(args.results))} is not a folder',
              file=sys.stderr)
        return 2
    if args.dry_run:
        for s in specs:
            state = 'complete' if is_complete(args.results, s) else 'pending'
            if spec_conflict(args.results, s):
                state = 'conflict (other settings)'
            print(f'{s.run_id:40s} episodes={s.episodes:<6d} {state}'
                  + (f' overrides={s.overrides_dict}' if s.overrides else ''))
        print(f'{len(specs)} run(s)')
        return 0
    rc = 0
    t0 = time.time()
    try:  # a report of runs made with other settings would carry this grid's labels
        check_specs(args.results, specs)
        summary = None if args.report_only else run_grid(
            specs, args.results, workers=args.workers, backend=args.backend,
            eval_episodes=args.eval_episodes, random_episodes=args.random_episodes)
    except SpecMismatchError as exc:
        print(f'ocm experiment: {exc}', file=sys.stderr)
        return 2
    if summary is not None:
        print(f'grid: {len(summary.finished)} finished, {len(summary.skipped)} skipped, '
              f'{len(summary.failed)} failed in {time.time() - t0:.0f} s')
        for name, why in summary.failed.items():
            print(f'  FAILED {name}: {why}', file=sys.stderr)
        if summary.interrupted:
            print('interrupted; rerun the same command to resume', file=sys.stderr)
            return 130
        rc = 1 if summary.failed else 0
    from .report import write_report
    paths = write_report(args.results, specs, command, plots=not args.no_plots)
    print((Path(paths['table.md'])).read_text())
    print('wrote ' + ', '.join(str(p) for p in paths.values()))
    return rc
