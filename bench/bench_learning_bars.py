"""Learning bars of issue 12: episodes until the greedy policy reaches 95% success.

Trains the default learner (`ocppo`) on a task for several seeds. Every `--eval-every`
training episodes (at the next update boundary) the greedy policy is evaluated on 100
seeded episodes (seeds 10000..10099, the batched abstract env); the script prints, per
seed and as the median, the episode count at which that success first reached
`--target` (95%), the final greedy success (of the best checkpoint and of the last
weights), and the wall time split into env steps, forward passes while acting, the update
(forward + backward + optimiser steps over the minibatches), the hindsight relabelling
done at the start of each update, and the evaluations.

    source scripts/env.sh
    python bench/bench_learning_bars.py --task b --seeds 0 1 2 [--episodes 400] \\
        [--eval-every 10] [--set key=value ...] [--until-target] \\
        [--start-after pick:green_block,place:red_cube]

``--start-after`` also evaluates the final weights on the same 100 scenes after those
scripted actions (the example puts a distractor onto task b's red cube, a state that
training rarely starts from).

Bars (issue 12): episodes to 95% <= 22 (a), 124 (b), 774 (c), 1844 (d); d in <= 60 s.
"""

import argparse
import statistics
import tempfile
import time


class _RewardLogger:
    """Keeps the training episodes' rewards (for the paper-style learning time)."""

    def __init__(self):
        self.rewards, self.success = [], []

    def episode(self, row):
        self.rewards.append(float(row['episode_reward']))
        self.success.append(bool(row['success']))

    def update(self, row):
        pass


def _timed(obj, name, bucket):
    raw = getattr(obj, name)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return raw(*args, **kwargs)
        finally:
            bucket[0] += time.perf_counter() - t
    setattr(obj, name, wrapper)


def parse_start(task, text: str) -> list:
    """'pick:green_block,place:red_cube' -> [(2, index of green_block), (3, ...)]."""
    from ocm_core.markov import SKILLS
    from ocm_core.task import load_task

    ids = list(load_task(task).object_ids)
    out = []
    for item in filter(None, text.split(',')):
        skill, _, obj = item.partition(':')
        if skill not in SKILLS or obj not in ids:
            raise SystemExit(f'--start-after: {item!r} is not skill:object with a skill of '
                             f'{SKILLS} and an object of {ids}')
        out.append((SKILLS.index(skill), ids.index(obj)))
    return out


def run_seed(task, seed, episodes, eval_every, target, overrides, until_target,
             start_after=None):
    import torch

    from ocm_learner.algos.ocppo import BatchedGreedyEvaluator, ObjectCentricPPO
    from ocm_learner.algos.onpolicy import OnPolicyRunner
    from ocm_learner.seeding import seed_everything
    from ocm_learner.train import _make_vec_env, resolve_config

    torch.set_num_threads(1)
    cfg = resolve_config(task, 'ocppo', 'ocm', episodes, overrides)
    seed_everything(seed)
    vec = _make_vec_env(task, cfg.num_envs, seed, 'ocm', False, cfg.backend,
                        vectorization=cfg.vectorization, observation='tokens')
    n_objects = int(vec.single_action_space.nvec[1])
    learner = ObjectCentricPPO(n_objects, cfg)
    t_env, t_fwd, t_upd, t_eval, t_her = [0.0], [0.0], [0.0], [0.0], [0.0]
    _timed(vec, 'step', t_env)
    _timed(learner, 'act', t_fwd)
    _timed(learner, 'value', t_fwd)
    _timed(learner, 'update', t_upd)
    if hasattr(learner, '_relabelled'):  # inside update: its share is reported apart
        _timed(learner, '_relabelled', t_her)
    log = _RewardLogger()
    runner = OnPolicyRunner(learner, vec, cfg, log, seed, cfg.total_episodes)
    runner.reset()
    evaluator = BatchedGreedyEvaluator(task, mask_actions=cfg.mask_actions)
    curve, reached, best = [], None, -1.0
    state = {'next': eval_every}

    def on_update(r):
        nonlocal reached, best
        if r.episodes < state['next'] and not r.finished():
            return
        while state['next'] <= r.episodes:
            state['next'] += eval_every
        t = time.perf_counter()
        s = evaluator.success(learner.actor)
        t_eval[0] += time.perf_counter() - t
        curve.append((r.episodes, s))
        best = max(best, s)
        if reached is None and s >= target:
            reached = r.episodes

    t0 = time.perf_counter()
    runner.run(lambda: until_target and reached is not None, on_update)
    wall = time.perf_counter() - t0
    final = evaluator.success(learner.actor)
    final_scripted = None
    if start_after:
        evaluator.start_after(start_after)
        final_scripted = evaluator.success(learner.actor)
    vec.close()
    try:  # docs/metrics.md; the learning time is relative to the run's own curve
        from ocm_experiment.metrics import paper_learning_time
        learning_time = int(paper_learning_time(log.rewards)) if log.rewards else None
    except ImportError:
        learning_time = None
    return {'seed': seed, 'task': task, 'num_envs': cfg.num_envs,
            'num_steps': cfg.num_steps, 'learning_time': learning_time,
            'train_success_last100': (sum(log.success[-100:]) / len(log.success[-100:])
                                      if log.success else None),
            'reached': reached, 'best': best, 'final': final,
            'final_scripted_start': final_scripted,
            'episodes': runner.episodes, 'wall': wall, 'env': t_env[0], 'forward': t_fwd[0],
            'update': t_upd[0] - t_her[0], 'hindsight': t_her[0], 'eval': t_eval[0],
            'curve': curve}


def machine() -> str:
    """CPU model, cores and vector ISA: the curves are the same for a seed on one
    machine, not across CPUs (float rounding of other kernels; docs/learners.md)."""
    import os
    import platform

    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open('/proc/cpuinfo') as info:
            for line in info:
                key, _, value = line.partition(':')
                if key.strip() == 'model name':
                    model = value.strip()
                elif key.strip() == 'flags':
                    flags = set(value.split())
                    break
    except OSError:
        pass
    isa = [f for f in ('avx512f', 'avx2', 'fma') if f in flags]
    return f'{model}, {os.cpu_count()} cores, {" ".join(isa) or "no AVX2"}'


def commit() -> str | None:
    """The checkout's commit, '+' when it has changes; None outside a git checkout."""
    from pathlib import Path
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=here,
                              capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'diff', '--quiet', 'HEAD'], cwd=here).returncode
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ('+' if dirty else '')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--task', default='b')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2])
    parser.add_argument('--episodes', type=int, default=None,
                        help="training budget (default: the learner's for the task)")
    parser.add_argument('--eval-every', type=int, default=10)
    parser.add_argument('--target', type=float, default=0.95)
    parser.add_argument('--until-target', action='store_true',
                        help='stop a seed once the greedy policy reaches the target')
    parser.add_argument('--json', default=None, metavar='PATH',
                        help='also write the per-seed rows and the summary as JSON')
    parser.add_argument('--set', dest='sets', action='append', default=[],
                        metavar='KEY=VALUE')
    parser.add_argument('--start-after', default=None, metavar='SKILL:OBJECT,...',
                        help='also evaluate the final weights after these scripted actions')
    args = parser.parse_args(argv)
    from ocm_learner.algos.config import parse_assignments

    overrides = parse_assignments(args.sets)
    start_after = parse_start(args.task, args.start_after) if args.start_after else None
    print(f'machine: {machine()}; commit {commit()}', flush=True)
    rows = []
    with tempfile.TemporaryDirectory():
        for seed in args.seeds:
            r = run_seed(args.task, seed, args.episodes, args.eval_every, args.target,
                         overrides, args.until_target, start_after)
            rows.append(r)
            other = (r['wall'] - r['env'] - r['forward'] - r['update'] - r['hindsight']
                     - r['eval'])
            print(f"task {args.task} seed {seed} (num_envs {r['num_envs']}, num_steps "
                  f"{r['num_steps']}): episodes to {args.target:.0%} "
                  f"{r['reached']}; paper-style learning time {r['learning_time']}; greedy "
                  f"success best {r['best']:.2f} last "
                  f"{r['final']:.2f} after {r['episodes']} episodes; wall {r['wall']:.1f} s "
                  f"(env {r['env']:.1f}, forward {r['forward']:.1f}, update "
                  f"{r['update']:.1f}, hindsight {r['hindsight']:.1f}, eval {r['eval']:.1f}, "
                  f"other {other:.1f})", flush=True)
            print('   curve: ' + ' '.join(f'{e}:{s:.2f}' for e, s in r['curve']), flush=True)
            if start_after:
                print(f"   final greedy success after --start-after {args.start_after}: "
                      f"{r['final_scripted_start']:.2f}", flush=True)
    reached = [r['reached'] if r['reached'] is not None else float('inf') for r in rows]
    learn = [r['learning_time'] for r in rows if r['learning_time'] is not None]
    walls = [r['wall'] for r in rows]
    summary = {
        'task': args.task, 'seeds': args.seeds, 'overrides': overrides,
        'reached_median': statistics.median(reached),
        'reached_min': min(reached), 'reached_max': max(reached),
        'learning_time_median': statistics.median(learn) if learn else None,
        'learning_time_min': min(learn) if learn else None,
        'learning_time_max': max(learn) if learn else None,
        'best_median': statistics.median(r['best'] for r in rows),
        'final_median': statistics.median(r['final'] for r in rows),
        'wall_median': statistics.median(walls), 'wall_min': min(walls),
        'wall_max': max(walls), 'machine': machine(), 'commit': commit(),
    }
    print(f"median over {len(rows)} seeds: episodes to {args.target:.0%} "
          f"{summary['reached_median']} (min {summary['reached_min']}, max "
          f"{summary['reached_max']}); paper-style learning time "
          f"{summary['learning_time_median']} (min {summary['learning_time_min']}, max "
          f"{summary['learning_time_max']}); best greedy success {summary['best_median']:.2f},"
          f" last {summary['final_median']:.2f}; wall {summary['wall_median']:.1f} s (min "
          f"{min(walls):.1f}, max {max(walls):.1f})")
    if start_after:
        scripted = [r['final_scripted_start'] for r in rows]
        summary['final_scripted_start_median'] = statistics.median(scripted)
        print(f'final greedy success after --start-after {args.start_after}: median '
              f'{statistics.median(scripted):.2f} (min {min(scripted):.2f}, max '
              f'{max(scripted):.2f})')
    if args.json:
        import json

        def finite(v):
            return None if v == float('inf') else v
        summary = {k: finite(v) for k, v in summary.items()}
        for r in rows:
            r['reached'] = finite(r['reached'])
        with open(args.json, 'w') as fh:
            json.dump({'summary': summary, 'runs': rows}, fh, indent=1)


if __name__ == '__main__':
    main()
