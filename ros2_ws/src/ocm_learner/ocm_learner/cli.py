"""Command line of the learner core: ``ocm train|evaluate|config`` (console script `ocm_learn`).

    python -m ocm_learner.cli train --task a [--algo ocppo|mappo|ppo|a3c] [--reward ocm] \\
        [--seed 0] [--episodes N] [--run-dir DIR] [--set key=value ...] [--no-resume] [--quiet]

Without ``--algo`` training uses the default learner, ``ocppo`` (object-centric PPO,
docs/learners.md); ``--algo mappo`` is the paper's configuration (Table 1's paper rows).
    python -m ocm_learner.cli evaluate --checkpoint PATH [--episodes 100] [--seed S] \\
        [--env abstract|physics] [--stochastic]
    python -m ocm_learner.cli config --algo mappo      # list the config fields

Exit codes: 0 ok, 1 env backend unavailable, 2 bad arguments (unknown task / algo / --set
key, missing checkpoint), 130 interrupted (checkpoint written).
"""

import argparse
from pathlib import Path
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ocm', description='Train and evaluate the ocm learners (OCPPO = object-centric '
        "PPO, the default; MAPPO = manipulation-set PPO, the paper's; PPO, A3C) on the "
        'abstract env.')
    sub = parser.add_subparsers(dest='command', required=True)
    tr = sub.add_parser('train', help='train one task / algo / reward / seed into a run dir')
    tr.add_argument('--task', required=True, help='task name (a, b, c, d) or a task YAML path')
    tr.add_argument('--algo', default=None,
                    help="ocppo (default: object-centric PPO) | mappo (the paper's "
                    'configuration) | ppo | a3c')
    tr.add_argument('--reward', default='ocm', help='ocm | linear (default ocm)')
    tr.add_argument('--seed', type=int, default=0)
    tr.add_argument('--episodes', type=int, default=None,
                    help="episode budget (default: the paper's for the task and algo)")
    tr.add_argument('--run-dir', type=Path, default=None,
                    help='default runs/<task>_<algo>_<reward>_s<seed>')
    tr.add_argument('--set', dest='sets', action='append', metavar='KEY=VALUE',
                    help='override a config field (repeatable); see `ocm config`')
    tr.add_argument('--no-resume', action='store_true',
                    help='start over (delete the run dir artefacts) instead of resuming')
    tr.add_argument('--quiet', action='store_true', help='no progress bar')
    ev = sub.add_parser('evaluate', help='evaluate a checkpoint on seeded episodes')
    ev.add_argument('--checkpoint', required=True, type=Path, help='.pt file or run dir')
    ev.add_argument('--episodes', type=int, default=100)
    ev.add_argument('--seed', type=int, default=10_000)
    ev.add_argument('--env', default='abstract', help='abstract | physics')
    ev.add_argument('--stochastic', action='store_true', help='sample instead of argmax')
    cf = sub.add_parser('config', help='list the config fields of an algorithm')
    cf.add_argument('--algo', required=True)
    return parser


def _fail(message: str) -> int:
    print(f'ocm: error: {message}', file=sys.stderr)
    return 2


def _train(args) -> int:
    from .algos.config import DEFAULT_ALGO, parse_assignments
    from .train import ConfigError, resolve_config, run_training, TrainingInterrupted

    args.algo = args.algo or DEFAULT_ALGO
    try:
        overrides = parse_assignments(args.sets)
        resolve_config(args.task, args.algo, args.reward, args.episodes, overrides)
    except ValueError as err:  # ConfigError is a ValueError
        return _fail(str(err))
    run_dir = args.run_dir or Path('runs') / f'{args.task}_{args.algo}_{args.reward}_s{args.seed}'
    print(f'training {args.algo} on task {args.task} ({args.reward} reward, seed {args.seed})'
          f' -> {run_dir}')
    try:
        out = run_training(args.task, args.algo, args.reward, args.seed, run_dir,
                           episodes=args.episodes, overrides=overrides,
                           resume=not args.no_resume, progress=not args.quiet)
    except TrainingInterrupted as stop:
        print(f'\n{stop}', file=sys.stderr)
        return 130
    except ConfigError as err:
        return _fail(str(err))
    from .algos.logger import read_metrics

    m = read_metrics(out / 'metrics.csv')
    last = m['success'][-100:]
    rew = m['episode_reward'][-100:]
    if last:
        print(f'done: {len(m["episode"])} episodes; last {len(last)}: success rate '
              f'{sum(last) / len(last):.3f}, mean reward {sum(rew) / len(rew):.3f}')
    print(f'run folder: {out}')
    return 0


def _evaluate(args) -> int:
    from .train import ConfigError, evaluate_checkpoint

    try:
        res = evaluate_checkpoint(args.checkpoint, episodes=args.episodes, seed=args.seed,
                                  backend=args.env, deterministic=not args.stochastic)
    except (ConfigError, FileNotFoundError) as err:
        return _fail(str(err))
    except ImportError as err:  # e.g. --env physics without ocm_skills / pybullet
        print(f'ocm: error: {err}', file=sys.stderr)
        return 1
    print(f'checkpoint: {args.checkpoint}')
    print(f'episodes: {res.episodes} (seeds {args.seed}..{args.seed + args.episodes - 1}, '
          f'env {args.env}, {"stochastic" if args.stochastic else "greedy"})')
    print(f'success rate: {res.success_rate:.3f}')
    print(f'mean reward: {res.mean_reward:.3f} (std {res.std_reward:.3f})')
    print(f'mean steps: {res.mean_steps:.2f}')
    return 0


def _config(args) -> int:
    from .algos.config import BOUNDS, config_to_dict, CONFIGS, describe

    if args.algo not in CONFIGS:
        return _fail(f'unknown algo {args.algo!r}; choose one of {", ".join(CONFIGS)}')
    cls = CONFIGS[args.algo]
    defaults = config_to_dict(cls())
    for name, doc in describe(cls).items():
        bound = f'  [{BOUNDS[name].describe(name)}]' if name in BOUNDS else ''
        print(f'{name} = {defaults[name]!r}{bound}\n    {doc}')
    return 0


def main(argv=None) -> int:
    """Entry point; returns the exit code (0 ok, 1 backend missing, 2 bad arguments, 130
    interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed usage + message
        return int(exc.code or 0)
    if args.command == 'train':
        return _train(args)
    if args.command == 'evaluate':
        return _evaluate(args)
    return _config(args)


if __name__ == '__main__':
    sys.exit(main())
