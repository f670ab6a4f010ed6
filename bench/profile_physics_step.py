"""How much of an in-process physics step is the physics itself (issue 10's 1.1x bar).

Runs ``--steps`` seeded random valid steps of an in-process `ManipulationEnv` on the
physics backend (the actions and episodes of bench/bench_graph_physics.py) and prints the
process CPU per step and the share of it inside `ocm_sim.world.World.step` (PyBullet's
``stepSimulation`` and the suction update, timed by a wrapper). Over the graph the same
physics runs in the sim node, so a graph step can be no cheaper than that share plus
every message the graph adds; compare the sim node's CPU seconds that
bench_graph_physics.py prints.

    source scripts/env.sh && python bench/profile_physics_step.py [--steps 40] [--task b]
"""
from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'bench'))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--steps', type=int, default=40)
    parser.add_argument('--warmup', type=int, default=6)
    parser.add_argument('--task', default='b')
    args = parser.parse_args(argv)

    from bench_graph_physics import timed_steps

    from ocm_learner.envs import ManipulationEnv
    import ocm_sim.world as world_module

    env = ManipulationEnv(args.task, backend='physics')
    env.reset(seed=1)
    timed_steps(env, args.warmup, first_seed=1000)
    step = world_module.World.step
    inside = {'s': 0.0, 'n': 0}

    def timed_step(self, n: int = 1) -> None:
        t0 = time.perf_counter()
        step(self, n)
        inside['s'] += time.perf_counter() - t0
        inside['n'] += int(n)

    world_module.World.step = timed_step
    cpu0, wall0 = time.process_time(), time.perf_counter()
    times, _skills = timed_steps(env, args.steps)
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    world_module.World.step = step
    env.close()
    print(f'profile_physics_step: task {args.task}, {args.steps} steps after {args.warmup} '
          f'untimed')
    print(f'in-process step: mean {1e3 * sum(times) / len(times):.1f} ms wall, process CPU '
          f'{1e3 * cpu / args.steps:.1f} ms per step ({wall:.2f} s wall in all)')
    print(f'inside World.step: {inside["s"]:.2f} s of {cpu:.2f} CPU s '
          f'({100 * inside["s"] / cpu:.0f} %), {inside["n"]} physics steps, '
          f'{1e6 * inside["s"] / max(1, inside["n"]):.0f} µs each')
    return 0


if __name__ == '__main__':
    sys.exit(main())
