"""Learner throughput: environment steps per second and updates per second of MAPPO and
PPO on the abstract environment (rollout + update, as in training).

    PYTHONPATH=ros2_ws/src/ocm_learner .venv/bin/python bench/bench_learner.py \\
        [--task a] [--updates 30] [--num-envs 4] [--num-steps 32] [--algos mappo ppo]
"""

import argparse
import os
from pathlib import Path
import platform
import shlex
import sys
import tempfile
import time

import torch


def bench(task, algo, updates, overrides, seed=0):
    from ocm_learner.algos.config import make_config
    from ocm_learner.algos.logger import RunLogger
    from ocm_learner.algos.mappo import MAPPO
    from ocm_learner.algos.onpolicy import OnPolicyRunner
    from ocm_learner.algos.ppo import PPO
    from ocm_learner.envs import make_vec_env

    cfg = make_config(algo, overrides)
    flat = algo == 'ppo'
    vec = make_vec_env(task, cfg.num_envs, seed, reward='ocm', flat=flat)
    obs_dim = vec.single_observation_space.shape[0]
    space = vec.single_action_space
    n_obj = int(space.n) // 4 if flat else int(space.nvec[1])
    learner = (PPO if flat else MAPPO)(obs_dim, n_obj, cfg)
    with tempfile.TemporaryDirectory() as tmp:
        logger = RunLogger(Path(tmp), tensorboard=False)
        runner = OnPolicyRunner(learner, vec, cfg, logger, seed, budget_episodes=10**9)
        runner.reset()
        update_time = [0.0]
        raw_update = learner.update

        def timed_update(buffer):
            t = time.perf_counter()
            out = raw_update(buffer)
            update_time[0] += time.perf_counter() - t
            return out
        learner.update = timed_update
        t0 = time.perf_counter()
        calls = {'n': 0}

        def stop():
            calls['n'] += 1
            return calls['n'] > updates
        runner.run(stop)
        total = time.perf_counter() - t0
        logger.close()
    vec.close()
    steps = updates * cfg.num_envs * cfg.num_steps
    return steps / total, updates / total, total, update_time[0]


def _cpu_model() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--task', default='a')
    parser.add_argument('--updates', type=int, default=60)
    parser.add_argument('--num-envs', type=int, default=None, help='default: config')
    parser.add_argument('--num-steps', type=int, default=None, help='default: config')
    parser.add_argument('--threads', type=int, default=1)
    parser.add_argument('--algos', nargs='+', default=['mappo', 'ppo'])
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    print('command:', shlex.join([sys.executable, *sys.argv]))
    print(f'machine: {_cpu_model()}, nproc={os.cpu_count()}, load average '
          f'{os.getloadavg()[0]:.1f}, torch {torch.__version__}, '
          f'torch threads {torch.get_num_threads()}')
    from ocm_learner.algos.config import MAPPOConfig

    defaults = MAPPOConfig()
    overrides = {'num_envs': args.num_envs or defaults.num_envs,
                 'num_steps': args.num_steps or defaults.num_steps}
    print(f'task {args.task}, {args.updates} updates of {overrides["num_envs"]} envs x '
          f'{overrides["num_steps"]} steps (default update_epochs / critic_epochs / '
          'minibatches)')
    for algo in args.algos:
        sps, ups, total, upd = bench(args.task, algo, args.updates, overrides)
        print(f'{algo:6s} env-steps/s {sps:8.0f}   updates/s {ups:6.2f}   ({total:.1f} s, '
              f'{100 * upd / total:.0f} % in updates)')


if __name__ == '__main__':
    main()
