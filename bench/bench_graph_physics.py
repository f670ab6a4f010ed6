"""A learner step over the physics graph against the same step in-process (issue 10).

Brings up the physics graph of ``./ocm graph`` without a learner (sim_node with the
PyBullet UR5, perception_node, the skill server on its graph backend, reward_node) on a
free DDS domain with the loopback-only profile, and times ``--steps`` learner steps
through `RosManipulationEnv` (the learner node's env: the ExecuteSkill goal via services,
the lockstep scene, ComputeReward) against the same number of steps of an in-process
`ManipulationEnv` on the physics backend. Both take seeded random valid actions from the
same action RNG over the same episode seeds; resets are not timed.

The bar: graph step <= 1.1x the in-process step (mean wall time). It prints both, the
ratio, the share of each skill, the CPU seconds each node process used during the timed
graph steps (a node that spins idle shows there: the skill server's arm interface once
used 8.8 CPU s of a 13.7 s run) and the load average, and exits 1 when the bar is missed.

    source scripts/env.sh && python bench/bench_graph_physics.py [--steps 60] [--task b]
"""
from __future__ import annotations

import argparse
from collections import defaultdict
import os
from pathlib import Path
import sys
import tempfile
import time

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'tests'))  # harness.domains: a DDS domain nobody else uses

RATIO_BAR = 1.1


def choose(rng: np.random.Generator, mask: np.ndarray) -> np.ndarray:
    """A uniformly drawn valid (skill, object) action of a (4, N) mask."""
    valid = np.argwhere(np.asarray(mask, bool).reshape(4, -1))
    return valid[rng.integers(len(valid))].astype(np.int64)


def timed_steps(env, steps: int, first_seed: int = 2000) -> tuple[list[float], list[str]]:
    """Wall time of ``steps`` env.step calls and the skill of each (resets not timed),
    the skill labelled with its simulated seconds and outcome (``pick[1.2s SUCCESS]``)."""
    rng = np.random.default_rng(0)
    seed = first_seed
    _obs, info = env.reset(seed=seed)
    times, skills = [], []
    while len(times) < steps:
        action = choose(rng, info['action_mask'])
        t0 = time.perf_counter()
        _obs, _r, term, trunc, info = env.step(action)
        times.append(time.perf_counter() - t0)
        skills.append(f"{info.get('skill', '?')}[{info.get('sim_time', float('nan')):.2f}s "
                      f"{info.get('outcome_name', '?')}]")
        if term or trunc:
            seed += 1
            _obs, info = env.reset(seed=seed)
    return times, skills


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (/proc/<pid>/stat)."""
    with open(f'/proc/{pid}/stat') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def by_skill(times: list[float], skills: list[str]) -> str:
    """'skill: n x mean ms' for each skill."""
    groups = defaultdict(list)
    for t, s in zip(times, skills):
        groups[s.split('[')[0]].append(t)
    return ', '.join(f'{s} {len(v)}x {1e3 * np.mean(v):.0f} ms' for s, v in sorted(groups.items()))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--steps', type=int, default=60)
    parser.add_argument('--warmup', type=int, default=6,
                        help='untimed steps first, each env (a client waits out the '
                        'discovery settle once, on its first call to each server)')
    parser.add_argument('--task', default='b')
    args = parser.parse_args(argv)

    from harness.domains import lease_domain
    from ocm_bringup import dds
    from ocm_bringup.graph import Graph, GraphConfig
    from ocm_learner.envs import ManipulationEnv
    from ocm_learner.learner_node import RosManipulationEnv
    from ocm_ros.client import RosSession, SkillClient
    from ocm_ros.ros_backend import RosBackend

    profile = REPO / 'ros2_ws/src/ocm_bringup/config/fastdds_localhost.xml'
    dds.apply_loopback(os.environ, profile)
    load_before = os.getloadavg()
    with lease_domain() as lease, tempfile.TemporaryDirectory(prefix='ocm_bench_') as tmp:
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        config = GraphConfig(task=args.task, mode='idle', backend='physics', log_dir=tmp)
        with RosSession('bench_graph_physics', domain_id=lease.domain_id) as session, \
                Graph(config, env=dict(os.environ), log=lambda text: None) as graph:
            graph.start(session)
            skills = SkillClient(session, timeout_s=120.0, goals_via_services=True)
            graph_env = RosManipulationEnv(args.task, RosBackend(args.task, skills), skills)
            graph_env.reset(seed=1)  # warm-up: the first reset loads the world
            timed_steps(graph_env, args.warmup, first_seed=1000)
            pids = {name: proc.pid for name, proc in graph.processes.items()}
            pids['bench client'] = os.getpid()
            cpu_before = {name: cpu_seconds(pid) for name, pid in pids.items()}
            wall_before = time.perf_counter()
            graph_times, graph_skills = timed_steps(graph_env, args.steps)
            graph_wall = time.perf_counter() - wall_before
            cpu_used = {name: cpu_seconds(pid) - cpu_before[name] for name, pid in pids.items()}
            graph.check()  # no node died meanwhile
    local_env = ManipulationEnv(args.task, backend='physics')
    local_env.reset(seed=1)
    timed_steps(local_env, args.warmup, first_seed=1000)
    local_times, local_skills = timed_steps(local_env, args.steps)
    local_env.close()
    load_after = os.getloadavg()

    g_mean, l_mean = np.mean(graph_times) * 1e3, np.mean(local_times) * 1e3
    ratio = g_mean / l_mean
    met = ratio <= RATIO_BAR
    print(f'bench_graph_physics: task {args.task}, {args.steps} steps each after '
          f'{args.warmup} untimed, seeded random '
          f'valid actions; load average before {load_before[0]:.2f} {load_before[1]:.2f} '
          f'{load_before[2]:.2f}, after {load_after[0]:.2f} {load_after[1]:.2f} '
          f'{load_after[2]:.2f}; {os.cpu_count()} cores')
    print(f'{"step":<32}{"mean ms":>9}{"p50 ms":>9}{"p99 ms":>9}')
    for name, samples in (('over the physics graph', graph_times),
                          ('in-process physics', local_times)):
        p50, p99 = np.percentile(samples, [50, 99]) * 1e3
        print(f'{name:<32}{np.mean(samples) * 1e3:>9.0f}{p50:>9.0f}{p99:>9.0f}')
    print(f'graph / in-process: {ratio:.2f}x, bar <= {RATIO_BAR:g}x: '
          f'{"met" if met else "MISSED"}')
    print(f'graph skills: {by_skill(graph_times, graph_skills)}')
    print(f'CPU s during the {graph_wall:.1f} s of timed graph steps: '
          + ', '.join(f'{name} {used:.2f}' for name, used in cpu_used.items()))
    print(f'in-process skills: {by_skill(local_times, local_skills)}')
    for name, times, labels in (('graph', graph_times, graph_skills),
                                ('in-process', local_times, local_skills)):
        slowest = sorted(zip(times, range(len(times)), labels), reverse=True)[:5]
        sim_s = sum(float(label.split('[')[1].split('s ')[0]) for label in labels)
        print(f'{name}: {sim_s:.1f} simulated s in all; slowest steps: '
              + ', '.join(f'#{k} {label} {1e3 * t:.0f} ms' for t, k, label in slowest))
    return 0 if met else 1


if __name__ == '__main__':
    sys.exit(main())
