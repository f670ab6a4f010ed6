#!/usr/bin/env python3
"""Abstract-environment throughput: decisions (env steps) per second.

Single env (ManipulationEnv, backend='abstract'), gymnasium SyncVectorEnv (make_vec_env 'sync') and
the numpy-batched form (make_vec_env 'batched'), random actions, autoreset.

    python bench/bench_abstract_env.py --task c --steps 5000 --num-envs 64
"""

import argparse
import os
from pathlib import Path
import platform
import shlex
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src' / 'ocm_learner'))

from ocm_learner.envs import make_env, make_vec_env  # noqa: E402


def bench_single(task, steps, seed):
    env = make_env(task)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    n = env.task.n_objects
    actions = np.stack([rng.integers(0, 4, steps), rng.integers(0, n, steps)], axis=1)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def bench_vector(task, steps, num_envs, seed, vectorization):
    venv = make_vec_env(task, num_envs, seed=seed, vectorization=vectorization)
    venv.reset()
    rng = np.random.default_rng(seed)
    n = venv.single_action_space.nvec[1]
    iters = max(1, steps // num_envs)
    t0 = time.perf_counter()
    for _ in range(iters):
        a = np.stack([rng.integers(0, 4, num_envs), rng.integers(0, n, num_envs)], axis=1)
        venv.step(a)
    return iters * num_envs / (time.perf_counter() - t0)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--task', default='c', help="task name or file (default 'c')")
    parser.add_argument('--steps', type=int, default=5000, help='decisions per measurement')
    parser.add_argument('--num-envs', type=int, default=64, help='vectorised width')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    print('command:', shlex.join([sys.executable] + sys.argv))
    print(f'machine: {platform.machine()} {platform.processor() or ""}, nproc '
          f'{os.cpu_count()}, python {platform.python_version()}, numpy {np.__version__}')
    print(f'task {args.task}, {args.steps} decisions, random actions')
    single = bench_single(args.task, args.steps, args.seed)
    print(f'single env                  : {single:10.0f} decisions/s')
    for vec in ('sync', 'batched'):
        rate = bench_vector(args.task, args.steps, args.num_envs, args.seed, vec)
        print(f'{vec:7s} vector env x{args.num_envs:<5d}   : {rate:10.0f} decisions/s')


if __name__ == '__main__':
    main()
